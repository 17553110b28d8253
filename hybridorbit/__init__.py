"""hybridorbit: autonomous low-Earth-orbit control (physics, missions, closed loop, CLIs)."""

__version__ = "0.1.0"
