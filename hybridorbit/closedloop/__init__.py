"""hybridorbit/closedloop."""
