"""One cadence for every periodic event of a run (checkpoints, log rows, validations): it fires
when a counter reaches the next multiple of its period.

Why multiples of the period and not "every N since the start": a resumed run then checkpoints,
logs and validates at the same counts as the uninterrupted run, whatever count it resumed at,
so the two runs' files line up row for row.
"""

from __future__ import annotations


def next_multiple(value: int, period: int) -> int:
    """The first multiple of ``period`` strictly above ``value`` (both counts >= 0)."""
    return (value // period + 1) * period


class Cadence:
    """Fires once when a growing counter reaches each multiple of ``period``.

    :param period: the counter's period (steps, episodes), >= 1.
    :param start: the counter's value now (0 for a new run, the checkpoint's on a resume):
        a multiple at or below it has fired already.

    A counter that jumps over several multiples at once (a vector step longer than the period)
    fires once for them: an event is a point of the run, not a debt to catch up on.
    """

    def __init__(self, period: int, start: int = 0) -> None:
        if not (isinstance(period, int) and period >= 1):
            raise ValueError(f"Cadence.period: must be an int >= 1, got {period!r}")
        self.period = period
        self.next = next_multiple(start, period)
        """The count at which the event fires next."""

    def due(self, value: int) -> bool:
        """True (and the next multiple armed) when ``value`` reached the armed multiple."""
        if value < self.next:
            return False
        self.next = next_multiple(value, self.period)
        return True
