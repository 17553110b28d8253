"""The J2-scale fit against the truth it was flown in: a coasting spacecraft under J2 x s."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.orbit_average import orbital_period_s
from hybridorbit.policies.classic.j2_ripple import J2RippleConfig, J2RippleCorrector
from tests.mission.helpers import coasting


def _coasted_states(j2_scale: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Truth states (n+1, 7) and times (n+1,) of the typical mission's orbit, coasted."""
    _, _, _, states, times = coasting(j2_scale, n_steps)
    return states, times


@pytest.fixture(scope="module")
def coasted() -> dict[float, tuple[np.ndarray, np.ndarray]]:
    return {s: _coasted_states(s, 300) for s in (1.0, 1.2, 0.9)}


def _corrected(states, times, noise_m: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    fit = J2RippleCorrector()
    period = float(orbital_period_s(mean_elements_fast(states[:1])[:, 0])[0])
    out = []
    for t, x in zip(times, states, strict=True):
        r = x[:3] + rng.normal(0.0, noise_m, 3)
        v = x[3:6] + rng.normal(0.0, noise_m * 1e-3, 3)
        out.append(fit.update(float(t), r, v))
    return fit, np.array(out), period


@pytest.mark.parametrize("scale", [1.0, 1.2, 0.9])
def test_fit_recovers_the_truths_j2_scale(coasted, scale: float) -> None:
    states, times = coasted[scale]
    fit, _, _ = _corrected(states, times)
    assert fit.fits > 0
    assert fit.scale_error == pytest.approx(scale - 1.0, abs=0.01)


def test_corrected_mean_a_is_the_truth_models_mean_a(coasted) -> None:
    # The truth-J2 mean a barely moves while coasting; the nominal one ripples by > 2 km.
    states, times = coasted[1.2]
    _, corrected, period = _corrected(states, times)
    nominal = mean_elements_fast(states)[:, 0]
    truth = mean_elements_fast(states, MU_EARTH, 1.2 * J2_EARTH)[:, 0]
    settled = times >= period
    assert np.ptp(nominal[settled]) > 2e3
    assert np.max(np.abs(corrected[settled, 0] - truth[settled])) < 0.1e3
    # Before a quarter orbit is seen the nominal model is kept (c = 0).
    early = times < 0.2 * period
    np.testing.assert_allclose(corrected[early, 0], nominal[early], atol=1e-6)


def test_fit_tolerates_navigation_noise(coasted) -> None:
    states, times = coasted[1.2]
    fit, _, _ = _corrected(states, times, noise_m=30.0)
    assert fit.scale_error == pytest.approx(0.2, abs=0.02)


@pytest.mark.parametrize("reported", [False, True])
def test_a_burn_inside_the_window(coasted, reported: bool) -> None:
    # A 1.1 m/s along-track impulse (a ~2 km step in a) is not a straight line in t. Not
    # reported, the windows that hold it are refused and c stays what the coast gave; reported
    # (dv_along_m_s), its 2 dv / n is taken out and the fit goes on.
    states, times = coasted[1.2]
    fit, _, _ = _corrected(states, times)
    v_hat = states[:, 3:6] / np.linalg.norm(states[:, 3:6], axis=1, keepdims=True)
    t0 = times[-1] + times[1]
    for k, (t, x) in enumerate(zip(times + t0, states, strict=True)):
        dv_m_s = 1.1 if k > 40 else 0.0
        told_m_s = 1.1 if (reported and k == 41) else 0.0
        fit.update(float(t), x[:3], x[3:6] + dv_m_s * v_hat[k], dv_along_m_s=told_m_s)
        if k == 42:
            fits, kept = fit.fits, fit.scale_error
        if k == 80:
            break
    assert kept == pytest.approx(0.2, abs=0.01)
    if reported:
        assert fit.fits == fits + 38 and fit.scale_error == pytest.approx(0.2, abs=0.01)
    else:
        assert (fit.fits, fit.scale_error) == (fits, kept)


BAD_SETTINGS = [("window_orbits", 0.0), ("min_span_orbits", 2.0),
                ("max_residual_m", float("nan")), ("max_scale_error", 1.5)]  # fmt: skip


@pytest.mark.parametrize(("field", "value"), BAD_SETTINGS)
def test_bad_settings_name_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        J2RippleConfig(**{field: value})


def test_raan_correction_is_small_across_zero() -> None:
    # The short-period raan term is ~1e-4 rad; across raan = 0 the osculating and nominal mean
    # values sit on either side of 2 pi, and their raw difference would be ~2 pi.
    from tests.policies._closed_loop import mean_state

    fit = J2RippleCorrector()
    fit.scale_error = 0.2
    worst = 0.0
    for u in np.linspace(0.0, 2 * np.pi, 13):
        for raan in (1e-6, 2 * np.pi - 1e-6):
            s = mean_state(6878e3, 98.0, raan=raan, u=float(u))
            corrected = fit.update(float(u), s[:3], s[3:6])
            nominal = mean_elements_fast(s[None, :6])[0]
            worst = max(worst, abs(np.angle(np.exp(1j * (corrected[4] - nominal[4])))))
    assert worst < 1e-4


BAD_SAMPLES = [((7e6, 0.0, float("nan")), (0.0, 7.5e3, 0.0), 0.0, "r_m"),
               ((7e6, 0.0), (0.0, 7.5e3, 0.0), 0.0, "r_m"),
               ((7e6, 0.0, 0.0), (0.0, 7.5e3, 0.0), float("inf"), "dv_along_m_s")]  # fmt: skip


@pytest.mark.parametrize(("r", "v", "dv", "needle"), BAD_SAMPLES)
def test_bad_samples_name_the_field(r, v, dv, needle: str) -> None:
    fit = J2RippleCorrector()
    with pytest.raises(ValueError, match=needle):
        fit.update(0.0, np.array(r), np.array(v), dv)
    assert fit.fits == 0 and fit.scale_error == 0.0
