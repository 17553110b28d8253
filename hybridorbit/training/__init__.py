"""hybridorbit/training."""
