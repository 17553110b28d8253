"""hybridorbit/conjunction."""
