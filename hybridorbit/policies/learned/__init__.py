"""hybridorbit/policies/learned."""
