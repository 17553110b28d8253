"""The 3D-Nc's faster evaluation (closed-loop cost): the sphere quadrature by one product of
per-row coefficients and point features, stage 1's last grid reused by stage 2, and the lazy
bracket of `first_safe_index`. Each gives the numbers of before, to round-off."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.conjunction import nc3d
from hybridorbit.conjunction.decide import first_safe_index
from hybridorbit.conjunction.nc3d import nc3d_batch
from hybridorbit.policies.classic.avoidance import assess
from tests.policies.test_avoidance_pc_method import _slow_estimate


def _pointwise_rate(ru, vu, ps, hbr):  # type: ignore[no-untyped-def]
    """The sphere rate point by point (dr and B dr formed at every point): the form before."""
    ainv, logdet, bs, csp = nc3d._condition_on_position(ps, hbr)
    log_z = 1.5 * np.log(2.0 * np.pi) + 0.5 * logdet
    u = nc3d._LEB_U
    dr = hbr[:, None, None] * u[None] - ru[:, None, :]
    d2 = np.sum(dr * np.einsum("mij,mpj->mpi", ainv, dr), axis=-1)
    mv = vu[:, None, :] + np.einsum("mij,mpj->mpi", bs, dr)
    flux = nc3d._expected_inflow(u, mv, csp)
    dens = np.exp(-log_z[:, None] - 0.5 * d2)
    out = hbr**2 * np.sum(flux * dens * nc3d._LEB_W, axis=-1)
    return np.where(out > 1e-300, out, 0.0)


def test_sphere_rate_equals_the_pointwise_form() -> None:
    rng = np.random.default_rng(3)
    m = 70  # more than one chunk
    hbr = rng.uniform(5.0, 20.0, m)
    ru = rng.normal(0.0, 1.0, (m, 3)) * rng.uniform(1.0, 400.0, (m, 1))
    vu = rng.normal(0.0, 1.0, (m, 3)) * rng.uniform(0.1, 1e4, (m, 1))
    g = rng.normal(0.0, 1.0, (m, 6, 6)) * np.array([100.0] * 3 + [0.1] * 3)[None, :, None]
    ps = g @ np.swapaxes(g, 1, 2)
    ps[5] = np.diag([50.0**2] * 3 + [0.0] * 3)  # zero velocity spread: deterministic inflow
    rate, _ = nc3d._sphere_rate(ru, vu, ps, hbr)
    ref = _pointwise_rate(ru, vu, ps, hbr)
    assert np.all(ref[ref > 0] > 1e-250)  # no underflow compared
    np.testing.assert_allclose(rate, ref, rtol=1e-11, atol=0.0)


@pytest.mark.parametrize(
    ("v_rel", "lead_s", "before"),
    [
        # stage 1 trims the window: stage 2 on a new grid
        (10.0, 1500.0, (0.0015795792084348033, 0.0006138332681909074)),
        # stage 1 keeps its window: stage 2 starts from its rates
        (30.0, 1200.0, (0.001730025660366833, 0.0007682750869759154)),
    ],
)
def test_nc3d_gives_the_values_of_before(
    v_rel: float, lead_s: float, before: tuple[float, float]
) -> None:
    """Slow co-orbital encounters, at their miss and three times it: 3D-Nc as the code
    computed it before these changes (point by point, no reuse, every row every iteration)."""
    c = assess(_slow_estimate(v_rel, lead_s), 3000.0, 60.0, pc_method="foster")
    assert c.cov1 is not None and c.cov2 is not None
    r1, v1 = c.own_at_tca[:, :3], c.own_at_tca[:, 3:]
    for f, pc in zip((1.0, 3.0), before, strict=True):
        res = nc3d_batch(r1, v1, c.cov1, r1 + f * c.miss, v1 + c.v_rel, c.cov2, np.array([10.0]))
        assert float(res.pc[0]) == pytest.approx(pc, rel=1e-13)
        assert int(res.n_times[0]) == 33


@pytest.mark.parametrize(("v_rel", "lead_s", "kept"), [(30.0, 1200.0, True), (10.0, 1500.0, False)])
def test_stage_two_reuses_a_kept_stage_one_grid(
    monkeypatch: pytest.MonkeyPatch, v_rel: float, lead_s: float, kept: bool
) -> None:
    rows: list[int] = []
    real = nc3d._rate

    def counting(t, *args):  # type: ignore[no-untyped-def]
        rows.append(t.shape[0])
        return real(t, *args)

    monkeypatch.setattr(nc3d, "_rate", counting)
    c = assess(_slow_estimate(v_rel, lead_s), 3000.0, 60.0, pc_method="foster")
    assert c.cov1 is not None and c.cov2 is not None
    r1, v1 = c.own_at_tca[:, :3], c.own_at_tca[:, 3:]
    res = nc3d_batch(r1, v1, c.cov1, r1 + c.miss, v1 + c.v_rel, c.cov2, np.array([10.0]))
    n = nc3d.N_START
    # Stage 1 once (17 points); a second 17-point grid only where the window was trimmed;
    # one Romberg halving.
    assert rows == ([n, n - 1] if kept else [n, n, n - 1])
    assert int(res.n_times[0]) == 2 * n - 1


@pytest.mark.parametrize("first", [0, 3, 4, 5, 6, 7, 8, 9, 20, 37, 100, 158, 159, 160, 999])
@pytest.mark.parametrize("start", [0, 3, 50])
def test_lazy_bracket_finds_the_same_index_with_fewer_evaluations(first: int, start: int) -> None:
    n = 160
    evaluated = {True: 0, False: 0}

    def safe_for(lazy: bool):  # type: ignore[no-untyped-def]
        def safe(idx: np.ndarray) -> np.ndarray:
            evaluated[lazy] += idx.size
            return idx >= first

        return safe

    eager = first_safe_index(safe_for(False), start, n)
    lazy = first_safe_index(safe_for(True), start, n, lazy=True)
    assert lazy == eager == (max(first, start) if max(first, start) < n else n)
    assert evaluated[True] <= evaluated[False]


def test_lazy_bracket_keeps_the_batched_answer_when_safety_is_not_monotone() -> None:
    """Only the first safe candidate of each stage counts, as in the batched bracket."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        pattern = rng.random(160) < rng.uniform(0.01, 0.5)
        start = int(rng.integers(0, 160))
        eager = first_safe_index(lambda i, p=pattern: p[i], start, 160)
        assert first_safe_index(lambda i, p=pattern: p[i], start, 160, lazy=True) == eager
