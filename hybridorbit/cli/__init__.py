"""hybridorbit/cli."""
