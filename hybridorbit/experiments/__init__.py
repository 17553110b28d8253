"""hybridorbit/experiments."""
