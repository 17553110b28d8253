"""The safety distances every mission scores its objects against, and the closed loop's filter
keeps (``hybridorbit.closedloop.parts.safety_config``): one definition."""

D_SAFE_CROSSING_M: float = 1000.0
"""Safety distance for crossing conjunctions [m] (the paper's threat: approach under 1 km)."""
D_SAFE_PROXIMITY_M: float = 200.0
"""Keep-out radius for proximity objects [m]."""
