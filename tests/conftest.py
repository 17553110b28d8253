"""Test-wide hygiene: no test leaks process-global floating-point state into the next one."""

import sys

import pytest


@pytest.fixture(autouse=True)
def _restore_denormals():
    # Training code calls torch.set_flush_denormal(True) (DESIGN: denormals slow this CPU badly);
    # that sets the CPU's flush-to-zero flag for the whole process, which breaks property tests
    # that draw subnormal floats. Undo it after every test that loaded torch.
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
