"""hybridorbit/policies/classic."""
