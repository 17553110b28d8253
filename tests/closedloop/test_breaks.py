"""Which objective an episode broke first and why (`hybridorbit.closedloop.breaks`), on a
hand-built series whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.closedloop.breaks import cause_label, first_break
from hybridorbit.mission.tasks import Avoid, Debris, Maintain, Mission

A_REF = 6_878_137.0
INC = 1.7


def _mission() -> Mission:
    deb = Debris(
        appear_s=300.0,
        depart_s=900.0,
        state0=np.zeros(7),
        ballistic_m2_kg=0.01,
        kind="crossing",
        tca_s=600.0,
        miss_m=500.0,
        rel_speed_m_s=7000.0,
        d_safe_m=1000.0,
    )
    tasks = (Maintain(0.0, A_REF, INC), Avoid(300.0, 900.0, (0,)))
    return Mission("hand", tasks, 1200.0, np.zeros(7), (deb,))


def _series(da: np.ndarray, est_da: np.ndarray) -> dict[str, np.ndarray]:
    """T = 40 decisions of 30 s; a 3-step -T avoidance burn at steps 10-12."""
    from hybridorbit.astro.elements import mean_to_rv

    t = np.arange(40) * 30.0
    mean = np.zeros((40, 6))
    mean[:, 0], mean[:, 3] = A_REF + da, INC
    est = np.zeros((40, 7))
    for k in range(40):
        r, v = mean_to_rv(np.array([A_REF + est_da[k], 0.0, 0.0, INC, 0.0, 0.01 * k]))
        est[k, :3], est[k, 3:6], est[k, 6] = r, v, 200.0
    cmd = np.zeros((40, 3))
    cmd[10:13, 1] = -1.0
    modes = np.array(["keep"] * 40, dtype="<U8")
    modes[10:13] = "avoid"
    return {
        "t_s": t,
        "truth_mean": mean,
        "truth_state": est.copy(),
        "est_state": est,
        "est_sigma": np.full((40, 6), 1.0),
        "cmd_nominal": cmd.copy(),
        "cmd_filtered": cmd,
        "policy_mode": modes,
        "min_distance_step_m": np.full((40, 1), 5000.0),
        "d_safe_m": np.array([1000.0]),
    }


def _metrics(left: bool) -> dict:
    return {
        "left_corridor": left,
        "keepout_violations": 0,
        "transfer_done": True,
        "transfer_closest": [],
        "reason": "complete",
    }


def test_an_avoidance_burn_that_leaves_the_corridor_is_named() -> None:
    da = np.where(np.arange(40) >= 13, -1200.0, -100.0)
    rec = first_break(_mission(), _series(da, da), _metrics(True), 1200.0, 1.0)
    first = rec["first"]
    assert rec["times"]["corridor"] == 390.0 and first["objective"] == "corridor"
    assert (first["phase"], first["element"], first["cause"]) == ("Avoid", "a", "burn")
    assert (first["burn"]["source"], first["burn"]["axis"]) == ("avoid", "T")
    assert first["burn"]["dv_m_s"] == pytest.approx(3 * 30.0 / 200.0)  # 1 N on 200 kg, 90 s
    assert cause_label(first) == "burn avoid T"


def test_an_exit_the_estimate_hid_is_the_estimate() -> None:
    da = np.where(np.arange(40) >= 30, 1100.0, 0.0)
    rec = first_break(_mission(), _series(da, np.zeros(40)), _metrics(True), 1200.0, 1.0)
    assert rec["first"]["cause"] == "estimate"
    assert rec["first"]["phase"] == "Maintain"  # t = 900 s: the Avoid window has closed


def test_nothing_broken_no_first() -> None:
    zeros = np.zeros(40)
    rec = first_break(_mission(), _series(zeros, zeros), _metrics(False), 1200.0, 1.0)
    assert rec["first"] is None and all(v is None for v in rec["times"].values())
