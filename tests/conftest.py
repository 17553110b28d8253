"""Test-wide hygiene: no test leaks process-global floating-point state into the next one."""

import sys

import pytest


@pytest.fixture(autouse=True)
def _restore_denormals():
    # Training code calls torch.set_flush_denormal(True) (denormals slow this CPU badly);
    # that sets the CPU's flush-to-zero flag for the whole process, which breaks property tests
    # that draw subnormal floats. Undo it after every test that loaded torch.
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)


@pytest.fixture
def one_torch_thread():
    # Two intra-op threads on the shared 2-core machine ran the SAC bandit test 30x slower (71 s
    # vs 2.3 s): oversubscription. The library's choice is 1 thread (configure_torch). Modules
    # that train networks use it with `pytestmark = pytest.mark.usefixtures("one_torch_thread")`.
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
