"""Shared pieces of the command-line entry points: one-line argument errors and exit code 2
(the range checks themselves are ``hybridorbit.checks``)."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad flag as one line on stderr and exits with code 2."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def fail(message: str) -> int:
    """Print a one-line error and return exit code 2 (for main() to return)."""
    # Messages can quote exceptions that span lines; the CLI contract is one line.
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2
