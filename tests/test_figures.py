"""Episode figures: every function writes a readable, non-blank PNG, atomically.

The series is synthetic but physical: a circular 500 km orbit from the two-body solution
(Curtis eq. 2.62 with the perifocal-to-ECI rotation, Curtis eq. 4.49 for e = 0), one debris object
on a straight relative pass 500 m from the spacecraft (the short-encounter model), two tasks.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.experiments import figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DPI = 60  # small images keep the suite fast; the layout is the same


def circular_orbit(t_s: np.ndarray, a_m: float, inc: float, raan: float) -> np.ndarray:
    """ECI r, v of a circular orbit, argument of latitude u = n t (shape (T, 6))."""
    n = np.sqrt(MU_EARTH / a_m**3)
    u = n * t_s
    p = np.array([np.cos(raan), np.sin(raan), 0.0])
    q = np.array([-np.sin(raan) * np.cos(inc), np.cos(raan) * np.cos(inc), np.sin(inc)])
    r = a_m * (np.cos(u)[:, None] * p + np.sin(u)[:, None] * q)
    v = np.sqrt(MU_EARTH / a_m) * (-np.sin(u)[:, None] * p + np.cos(u)[:, None] * q)
    return np.concatenate([r, v], axis=1)


def synthetic_series(n_steps: int = 240, dt_s: float = 30.0, with_debris: bool = True) -> dict:
    """A two-task episode (Maintain, then a 20 km raise) with one 500 m debris pass."""
    rng = np.random.default_rng(7)
    t = np.arange(n_steps) * dt_s
    a0 = R_EARTH + 500e3
    inc, raan = np.radians(97.4), np.radians(30.0)
    rv = circular_orbit(t, a0, inc, raan)
    mass = 500.0 - 1e-4 * t
    truth = np.concatenate([rv, mass[:, None]], axis=1)

    t_switch = t[n_steps // 2] if n_steps > 1 else 0.0
    transfer = t >= t_switch
    target_a = np.where(transfer, a0 + 20e3, a0)
    ramp = np.clip((t - t_switch) / max(t[-1] - t_switch, 1.0), 0.0, 1.0)
    mean_a = np.where(transfer, a0 + 20e3 * ramp, a0 + 200.0 * np.sin(t / 900.0))
    mean = np.zeros((n_steps, 6))
    mean[:, 0] = mean_a
    mean[:, 3] = inc + np.radians(0.003) * np.sin(t / 1300.0)
    mean[:, 4] = raan
    mean[:, 5] = np.sqrt(MU_EARTH / a0**3) * t

    sigma = np.empty((n_steps, 6))
    sigma[:, :3] = 30.0 * np.exp(-t / 2000.0)[:, None] + 5.0
    sigma[:, 3:] = 0.05 * np.exp(-t / 2000.0)[:, None] + 0.01
    est = truth.copy()
    est[:, :6] += rng.normal(size=(n_steps, 6)) * sigma

    nominal = np.stack(
        [0.3 * np.sin(t / 500.0), np.where(transfer, 0.9, 0.1 * np.cos(t / 700.0)), 0.05 + 0 * t],
        axis=1,
    )
    filtered = nominal.copy()
    i_ca = n_steps // 4
    window = (np.arange(n_steps) >= i_ca - 5) & (np.arange(n_steps) <= i_ca + 2)
    filtered[window, 0] = 0.8
    active = window.copy()

    series = {
        "t_s": t,
        "truth_state": truth,
        "est_state": est,
        "est_sigma": sigma,
        "truth_mean": mean,
        "target_a_m": target_a,
        "target_inc_rad": np.full(n_steps, inc),
        "cmd_nominal": nominal,
        "cmd_filtered": filtered,
        "filter_active": active,
        "reward_total": -np.abs(mean_a - target_a) / 1e3,
        "task_names": np.array(["Maintain", "Transfer"]),
        "task_start_s": np.array([0.0, t_switch]),
        "task_end_s": np.array([t_switch, t[-1] + dt_s]),
        "method": np.array("sac"),
        "scenario": np.array("typical"),
    }
    if with_debris:
        t_ca = t[i_ca]
        r_hat = rv[i_ca, :3] / np.linalg.norm(rv[i_ca, :3])
        h = np.cross(rv[i_ca, :3], rv[i_ca, 3:6])
        n_hat = h / np.linalg.norm(h)
        rel = 500.0 * r_hat + (t - t_ca)[:, None] * 10e3 * n_hat
        deb = np.concatenate([rv[:, :3] + rel, rv[:, 3:6] + 10e3 * n_hat, np.ones((n_steps, 1))], 1)
        visible = np.abs(t - t_ca) <= 600.0
        deb[~visible] = np.nan
        dist = np.where(visible, np.linalg.norm(rel, axis=1), np.nan)
        series["distance_m"] = dist[:, None]
        series["d_safe_m"] = np.array([200.0])
        series["debris_state"] = deb[:, None, :]
    else:
        series["distance_m"] = np.zeros((n_steps, 0))
        series["d_safe_m"] = np.zeros(0)
        series["debris_state"] = np.zeros((n_steps, 0, 7))
    return series


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    # A blank canvas has one colour; a drawn figure has lines, text and shading.
    assert np.unique(img.reshape(-1, img.shape[-1]), axis=0).shape[0] > 20
    leftovers = [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []


def test_synthetic_series_is_physical() -> None:
    # The fixture itself: a circular orbit keeps |r| = a and |v| = sqrt(mu/a) (vis-viva),
    # and the sampled miss distance is the 500 m the pass was built with.
    s = synthetic_series()
    a0 = R_EARTH + 500e3
    np.testing.assert_allclose(np.linalg.norm(s["truth_state"][:, :3], axis=1), a0, rtol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(s["truth_state"][:, 3:6], axis=1), np.sqrt(MU_EARTH / a0), rtol=1e-12
    )
    assert np.nanmin(s["distance_m"]) == pytest.approx(500.0, rel=1e-9)


def test_each_figure_writes_a_valid_png(tmp_path: Path) -> None:
    s = synthetic_series()
    other = synthetic_series()
    other["cmd_filtered"] = 0.5 * other["cmd_filtered"]
    other["method"] = np.array("traditional")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        written = [
            figures.plot_trajectory_3d(s, tmp_path / "traj.png", dpi=DPI),
            figures.plot_thrust_rtn(
                [s, other], ["SAC", "traditional"], tmp_path / "thrust.png", f_max_n=20.0, dpi=DPI
            ),
            figures.plot_element_errors(s, tmp_path / "elem.png", dpi=DPI),
            figures.plot_distances(s, tmp_path / "dist.png", dpi=DPI),
            figures.plot_estimation_errors(s, tmp_path / "est.png", dpi=DPI),
        ]
    for path in written:
        assert_png(path)


def test_write_episode_figures_from_npz(tmp_path: Path) -> None:
    # Round trip through the on-disk format the loop writes (strings without pickle).
    npz = tmp_path / "timeseries.npz"
    np.savez_compressed(npz, **synthetic_series())
    with np.load(npz, allow_pickle=False) as loaded:
        comp = synthetic_series()
        comp["method"] = np.array("traditional")
        paths = figures.write_episode_figures(loaded, tmp_path / "fig", comparison=comp, dpi=DPI)
    assert sorted(p.name for p in paths) == sorted(figures.FIGURE_NAMES.values())
    for p in paths:
        assert_png(p)


def test_no_debris_skips_distances(tmp_path: Path) -> None:
    s = synthetic_series(with_debris=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Comparison as a mapping column title -> series.
        paths = figures.write_episode_figures(s, tmp_path, comparison={"LQR": s}, dpi=DPI)
        alone = figures.plot_distances(s, tmp_path / "alone.png", dpi=DPI)
    names = {p.name for p in paths}
    assert "distances.png" not in names
    assert names == set(figures.FIGURE_NAMES.values()) - {"distances.png"}
    for p in [*paths, alone]:
        assert_png(p)


@pytest.mark.parametrize("case", ["one_step", "nan_gaps_one_task"])
def test_degenerate_series(tmp_path: Path, case: str) -> None:
    if case == "one_step":
        s = synthetic_series(n_steps=1)
    else:
        s = synthetic_series(n_steps=60)
        for key in ("truth_state", "est_state", "truth_mean", "cmd_filtered", "distance_m"):
            s[key] = s[key].astype(float).copy()
            s[key][20:30] = np.nan
        s["target_a_m"][:] = np.nan  # no orbit target active at all
        s["task_names"] = np.array(["Avoid"])
        s["task_start_s"] = np.array([0.0])
        s["task_end_s"] = np.array([s["t_s"][-1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paths = figures.write_episode_figures(s, tmp_path, dpi=DPI)
    assert len(paths) == 5
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC


def test_malformed_series_leaves_no_file(tmp_path: Path) -> None:
    s = synthetic_series(n_steps=20)
    bad = dict(s, truth_state=s["truth_state"][:, :3])
    target = tmp_path / "traj.png"
    with pytest.raises(ValueError, match="truth_state"):
        figures.plot_trajectory_3d(bad, target)
    missing = {k: v for k, v in s.items() if k != "cmd_filtered"}
    with pytest.raises(ValueError, match="cmd_filtered"):
        figures.plot_thrust_rtn([missing], None, tmp_path / "thrust.png")
    with pytest.raises(ValueError, match="labels"):
        figures.plot_thrust_rtn([s], ["a", "b"], tmp_path / "thrust.png")
    assert list(tmp_path.iterdir()) == []


def test_render_failure_keeps_previous_file(tmp_path: Path, monkeypatch) -> None:
    # A failure inside savefig must leave the last good figure untouched, not a torn one.
    from matplotlib.figure import Figure

    target = tmp_path / "elem.png"
    figures.plot_element_errors(synthetic_series(n_steps=20), target, dpi=DPI)
    before = target.read_bytes()

    def broken(self, fname, **kwargs):
        fname.write(PNG_MAGIC + b"partial")
        raise RuntimeError("renderer died")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(RuntimeError, match="renderer died"):
        figures.plot_element_errors(synthetic_series(n_steps=20), target, dpi=DPI)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["elem.png"]


def fast_pass_between_samples(dt_s: float = 30.0) -> dict:
    """The synthetic episode with its 500 m pass half-way between two decisions.

    The object crosses at 10 km/s, so the decision samples either side are 150 km away while the
    true closest approach (the loop's ``min_distance_step_m``) is 500 m: exact here, because the
    relative motion is a straight line.
    """
    s = synthetic_series(dt_s=dt_s)
    t = s["t_s"]
    i_ca = t.size // 4
    t_ca = t[i_ca] + dt_s / 2.0
    own = s["truth_state"]
    r_hat = own[i_ca, :3] / np.linalg.norm(own[i_ca, :3])
    h = np.cross(own[i_ca, :3], own[i_ca, 3:6])
    n_hat = h / np.linalg.norm(h)
    visible = np.abs(t - t_ca) <= 600.0

    def rel(time: np.ndarray) -> np.ndarray:
        return 500.0 * r_hat + (time - t_ca)[:, None] * 10e3 * n_hat

    deb = np.concatenate([own[:, :3] + rel(t), own[:, 3:6] + 10e3 * n_hat, np.ones((t.size, 1))], 1)
    deb[~visible] = np.nan
    s["debris_state"] = deb[:, None, :]
    s["distance_m"] = np.where(visible, np.linalg.norm(rel(t), axis=1), np.nan)[:, None]
    # Per interval [t_i, t_i+1]: the straight line's closest point, clipped to the interval.
    t_next = np.append(t[1:], t[-1])
    both = visible & np.append(visible[1:], False)
    closest = np.linalg.norm(rel(np.clip(t_ca, t, t_next)), axis=1)
    s["min_distance_step_m"] = np.where(both, closest, s["distance_m"][:, 0])[:, None]
    return s


def _distance_figure_texts(series: dict, tmp_path: Path, monkeypatch) -> tuple[list[str], object]:
    captured = {}
    real_save = figures._save

    def keep(fig, path, dpi):  # type: ignore[no-untyped-def]
        captured["fig"] = fig
        return real_save(fig, path, dpi)

    monkeypatch.setattr(figures, "_save", keep)
    path = figures.plot_distances(series, tmp_path / "dist.png", dpi=DPI)
    assert_png(path)
    ax = captured["fig"].axes[0]
    return [t.get_text() for t in ax.texts], ax


def test_distances_label_the_true_closest_approach_between_samples(
    tmp_path: Path, monkeypatch
) -> None:
    s = fast_pass_between_samples()
    assert np.nanmin(s["distance_m"]) > 100e3  # what the decision samples alone would say
    assert np.nanmin(s["min_distance_step_m"]) == pytest.approx(500.0, rel=1e-9)
    texts, ax = _distance_figure_texts(s, tmp_path, monkeypatch)
    labels = [t for t in texts if "500 m" in t]
    assert labels, texts
    assert not any("150.0 km" in t for t in texts), texts
    # The marker sits at the true time of the pass (mid-interval) and inside the y range.
    t_ca_h = (s["t_s"][s["t_s"].size // 4] + 15.0) / 3600.0
    assert f"t = {t_ca_h:.2f} h" in labels[0]
    assert ax.get_ylim()[0] < 0.5


def test_closest_approach_matches_the_metrics_definition() -> None:
    s = fast_pass_between_samples()
    ((t_s, d_m),) = figures.closest_approaches(s)
    # metrics.json's min_distance_m is the nanmin of min_distance_step_m per object.
    assert d_m == float(np.nanmin(s["min_distance_step_m"][:, 0]))
    assert t_s == pytest.approx(s["t_s"][s["t_s"].size // 4] + 15.0, abs=0.5)
    # Without the loop's between-sample series the sampled minimum is all there is.
    sampled = {k: v for k, v in s.items() if k != "min_distance_step_m"}
    ((_, d_sampled),) = figures.closest_approaches(sampled)
    assert d_sampled == pytest.approx(float(np.nanmin(s["distance_m"])))
