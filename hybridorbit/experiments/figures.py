"""Episode figures from a closed-loop time series (``timeseries.npz``, TIMESERIES_CONTRACT.md).

Every function takes the loaded arrays (any mapping, e.g. ``np.load(path, allow_pickle=False)``)
and an output path, renders with matplotlib's Agg canvas and writes the PNG atomically
(``hybridorbit.io.atomic_write``): a failure while rendering leaves no file, and an interrupted
write leaves the old file or the complete new one.

Figures use the object API (``matplotlib.figure.Figure`` on a ``FigureCanvasAgg``), never pyplot,
so rendering selects the Agg backend for its own figure only, keeps no global figure registry and
does not change the backend of a process that also shows figures interactively.

Units at this edge: km, hours, degrees, newtons (SI inside the arrays).

- ``plot_trajectory_3d``: ECI trajectory, Earth wireframe, debris tracks, closest approaches.
- ``plot_thrust_rtn``: the paper's figure 4.2 (a)-(c), filtered RTN thrust per method.
- ``plot_element_errors``: mean a and inclination error to the active target with the tolerance.
- ``plot_distances``: distance to each object (log) with each d_safe and its true closest
  approach (``closest_approaches``: between decisions, as metrics.json's ``min_distance_m``).
- ``plot_estimation_errors``: navigation error against the filter's 3-sigma.
- ``write_episode_figures``: all of the above with fixed file names.
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Literal

import numpy as np
from numpy.typing import NDArray

from hybridorbit.io import atomic_write

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import Axes3D

logger = logging.getLogger(__name__)

Series = Mapping[str, Any]
"""A loaded time series: array name -> array (an ``NpzFile`` or a plain dict)."""

Floats = NDArray[np.float64]

R_EARTH_KM: float = 6378.137
"""Earth's equatorial radius [km] for the wireframe sphere (docs/ARCHITECTURE.md R_E)."""

F_MAX_N: float = 20.0
"""Default thrust per axis [N] that scales the normalised command (paper eq. 3)."""

A_TOL_KM: float = 1.0
"""Default mean semi-major-axis corridor half-width [km]."""

INC_TOL_DEG: float = 0.01
"""Default inclination tolerance half-width [deg]."""

DPI: int = 130
"""Default resolution of the written PNGs [dots per inch]."""

FIGURE_NAMES: dict[str, str] = {
    "trajectory": "trajectory_3d.png",
    "thrust": "thrust_rtn.png",
    "elements": "element_errors.png",
    "distances": "distances.png",
    "estimation": "estimation_errors.png",
}
"""Fixed file names written by ``write_episode_figures``."""

_TASK_COLOURS: dict[str, str] = {
    "maintain": "#2ca02c",
    "avoid": "#d62728",
    "transfer": "#1f77b4",
}
_OTHER_TASK_COLOURS = ("#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf", "#7f7f7f")
_OBJECT_COLOURS = (
    "#d62728",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
    "#7f7f7f",
)
_AXIS_NAMES = ("radial", "transverse", "normal")
_AXIS_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")


# --------------------------------------------------------------------------------------------
# Reading and checking the series
# --------------------------------------------------------------------------------------------


def _array(series: Series, key: str, tail: tuple[int, ...] | None = None) -> NDArray[Any]:
    """``series[key]`` as an array, checked to have shape (T, *tail) when ``tail`` is given."""
    if key not in series:
        raise ValueError(f"series is missing the array {key!r} (TIMESERIES_CONTRACT.md)")
    arr = np.asarray(series[key])
    if tail is not None:
        if arr.ndim != 1 + len(tail) or tuple(arr.shape[1:]) != tail:
            want = ", ".join(["T", *(str(n) for n in tail)])
            raise ValueError(f"series[{key!r}] has shape {arr.shape}; expected ({want})")
    return arr


def _float(series: Series, key: str, tail: tuple[int, ...] | None = None) -> Floats:
    try:
        return _array(series, key, tail).astype(float)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("series"):
            raise
        raise ValueError(f"series[{key!r}] is not numeric: {exc}") from exc


def _time_h(series: Series) -> Floats:
    t = _float(series, "t_s", ())
    if t.size == 0:
        raise ValueError("series['t_s'] is empty; need T >= 1 decision steps")
    return t / 3600.0


def _check_len(name: str, arr: NDArray[Any], n: int) -> None:
    if arr.shape[0] != n:
        raise ValueError(f"series[{name!r}] has {arr.shape[0]} rows; t_s has T = {n}")


def _text(series: Series, key: str, default: str) -> str:
    if key not in series:
        return default
    arr = np.asarray(series[key])
    if arr.size == 0:
        return default
    return str(arr.reshape(-1)[0])


def _n_objects(series: Series, n_steps: int) -> int:
    if "distance_m" not in series:
        return 0
    dist = np.asarray(series["distance_m"])
    if dist.ndim != 2 or dist.shape[0] != n_steps:
        raise ValueError(f"series['distance_m'] has shape {dist.shape}; expected (T={n_steps}, K)")
    return int(dist.shape[1])


def _tasks(series: Series) -> list[tuple[str, float, float]]:
    """(name, start h, end h) of each task window; empty when the series has no timeline."""
    if "task_names" not in series:
        return []
    names = np.asarray(series["task_names"]).reshape(-1)
    start = _float(series, "task_start_s").reshape(-1)
    end = _float(series, "task_end_s").reshape(-1)
    if not names.size == start.size == end.size:
        raise ValueError(
            f"task_names, task_start_s, task_end_s have sizes {names.size}, {start.size}, "
            f"{end.size}; they must match"
        )
    return [(str(n), s / 3600.0, e / 3600.0) for n, s, e in zip(names, start, end, strict=True)]


def _task_colour(name: str, table: dict[str, str]) -> str:
    key = name.lower()
    if key not in table:
        table[key] = _TASK_COLOURS.get(
            key, _OTHER_TASK_COLOURS[len(table) % len(_OTHER_TASK_COLOURS)]
        )
    return table[key]


# --------------------------------------------------------------------------------------------
# Rendering helpers
# --------------------------------------------------------------------------------------------


def _new_figure(
    figsize: tuple[float, float], layout: Literal["constrained"] | None = "constrained"
) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str], dpi: int) -> Path:
    """Render to memory first so that a rendering error never touches ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    data = buf.getvalue()

    def write(handle: BinaryIO) -> None:
        handle.write(data)

    out = atomic_write(path, write)
    logger.debug("wrote %s (%d bytes)", out, len(data))
    return out


def _line_style(n_steps: int) -> dict[str, Any]:
    # A single sample draws no line segment; a marker keeps it visible.
    return {"marker": "o", "ms": 3} if n_steps < 3 else {}


def _span_drawn(start: float, end: float) -> bool:
    return bool(np.isfinite(start) and np.isfinite(end) and end > start)


def _legend_below(
    fig: Figure, handles: list[Any], labels: list[str] | None = None, **kwargs: Any
) -> None:
    """One legend under the axes, wrapped to the figure's width so that no entry is cut off."""
    if not handles:
        return
    width_in = float(fig.get_figwidth())
    ncol = max(1, min(len(handles), int(width_in // 2.0)))
    if labels is None:
        labels = [h.get_label() for h in handles]
    fig.legend(
        handles, labels, loc="outside lower center", ncol=ncol, fontsize=8, frameon=False, **kwargs
    )


def _shade_tasks(ax: Axes, tasks: list[tuple[str, float, float]], colours: dict[str, str]) -> None:
    for name, start, end in tasks:
        if not _span_drawn(start, end):
            continue
        ax.axvspan(start, end, color=_task_colour(name, colours), alpha=0.10, lw=0, zorder=0)
        ax.axvline(start, color="0.55", lw=0.6, ls=":", zorder=0.5)


def _task_handles(tasks: list[tuple[str, float, float]], colours: dict[str, str]) -> list[Any]:
    from matplotlib.patches import Patch

    seen: dict[str, Any] = {}
    for name, start, end in tasks:
        if name not in seen and _span_drawn(start, end):
            seen[name] = Patch(
                facecolor=_task_colour(name, colours), alpha=0.25, label=f"task: {name}"
            )
    return list(seen.values())


def _time_limits(ax: Axes, t_h: Floats, tasks: list[tuple[str, float, float]]) -> None:
    finite = t_h[np.isfinite(t_h)]
    if finite.size == 0:
        return
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo <= 0.0:
        # One decision step: show a small window instead of a singular axis.
        pad = 0.05
        lo, hi = lo - pad, hi + pad
    ax.set_xlim(lo, hi)


def _centre_note(ax: Axes, message: str) -> None:
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _no_data(ax: Axes, message: str) -> None:
    _centre_note(ax, message)
    ax.set_xticks([])
    ax.set_yticks([])


def _positive_log_or_linear(ax: Axes, values: Floats) -> bool:
    """Log y-scale when there is positive finite data; else stay linear (no log warnings)."""
    v = values[np.isfinite(values)]
    if v.size and np.any(v > 0):
        ax.set_yscale("log")
        return True
    return False


def _title(series: Series, what: str) -> str:
    method = _text(series, "method", "")
    scenario = _text(series, "scenario", "")
    bits = [b for b in (method, scenario) if b]
    return f"{what} ({', '.join(bits)})" if bits else what


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def _debris_positions_km(series: Series, n: int, k_obj: int) -> Floats:
    """(T, K, 3) ECI positions [km] of the objects from ``debris_state``, shape-checked."""
    deb = _float(series, "debris_state")
    if deb.shape != (n, k_obj, 7):
        raise ValueError(
            f"series['debris_state'] has shape {deb.shape}; expected ({n}, {k_obj}, 7)"
        )
    return deb[..., :3] / 1e3


def _draw_earth(ax: Axes3D) -> None:
    # Earth: translucent wireframe, coarse enough not to hide the orbit behind it.
    u = np.linspace(0.0, 2.0 * np.pi, 37)
    v = np.linspace(0.0, np.pi, 19)
    ex = R_EARTH_KM * np.outer(np.cos(u), np.sin(v))
    ey = R_EARTH_KM * np.outer(np.sin(u), np.sin(v))
    ez = R_EARTH_KM * np.outer(np.ones_like(u), np.cos(v))
    ax.plot_wireframe(ex, ey, ez, rstride=2, cstride=2, color="0.6", alpha=0.25, lw=0.4)


def _draw_own_track(fig: Figure, ax: Axes3D, r_km: Floats, t_h: Floats, ok: NDArray[Any]) -> None:
    """The spacecraft's path coloured by time [h] (with its colour bar), start and end marked."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    seg_ok = ok[:-1] & ok[1:]
    if np.any(seg_ok):
        segs = np.stack([r_km[:-1], r_km[1:]], axis=1)[seg_ok]
        t_mid = 0.5 * (t_h[:-1] + t_h[1:])[seg_ok]
        lc = Line3DCollection(segs, cmap="viridis", lw=1.8)
        lc.set_array(t_mid)
        ax.add_collection3d(lc)
        cb = fig.colorbar(lc, ax=ax, shrink=0.6, pad=0.02)
        cb.set_label("time [h]")
    if np.any(ok):
        first, last = np.flatnonzero(ok)[[0, -1]]
        ax.scatter(*r_km[first], marker="^", s=40, color="k", label="start", depthshade=False)
        if last != first:
            ax.scatter(*r_km[last], marker="s", s=30, color="k", label="end", depthshade=False)


def _draw_debris_tracks(
    ax: Axes3D,
    deb_km: Floats,
    dist_m: Floats,
    r_km: Floats,
    t_h: Floats,
    ok: NDArray[Any],
) -> None:
    """Each visible object's track and a star on the spacecraft at its smallest sampled distance."""
    k_obj = deb_km.shape[1]
    marked = False
    for k in range(k_obj):
        colour = _OBJECT_COLOURS[k % len(_OBJECT_COLOURS)]
        track = deb_km[:, k]
        vis = np.all(np.isfinite(track), axis=1)
        if not np.any(vis):
            continue
        label = f"object {k}" if k_obj <= 8 else ("objects" if k == 0 else None)
        ax.plot(*np.where(vis[:, None], track, np.nan).T, color=colour, lw=1.0, label=label)
        dk = np.where(np.isfinite(dist_m[:, k]), dist_m[:, k], np.inf)
        i = int(np.argmin(dk))
        if not (np.isfinite(dk[i]) and ok[i]):
            continue
        ax.scatter(
            *r_km[i],
            marker="*",
            s=110,
            color=colour,
            edgecolor="k",
            lw=0.5,
            depthshade=False,
            zorder=5,
            label="closest approach" if not marked else None,
        )
        marked = True
        ax.text(
            *r_km[i],
            f"   {_fmt_dist(dk[i])} at {t_h[i]:.2f} h",
            fontsize=7,
            color="k",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7},
        )


def _equal_axes_km(ax: Axes3D, own_km: Floats, deb_km: Floats | None) -> None:
    """Equal scaling: one cube [km] around the finite data and the Earth, axes labelled."""
    pts = [own_km] if own_km.size else []
    if deb_km is not None:
        d = deb_km.reshape(-1, 3)
        pts.append(d[np.all(np.isfinite(d), axis=1)])
    pts.append(np.array([[-R_EARTH_KM] * 3, [R_EARTH_KM] * 3]))
    allp = np.concatenate(pts, axis=0)
    centre = 0.5 * (allp.max(axis=0) + allp.min(axis=0))
    half = 0.5 * float(np.max(allp.max(axis=0) - allp.min(axis=0))) * 1.02
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x ECI [km]")
    ax.set_ylabel("y ECI [km]")
    ax.set_zlabel("z ECI [km]")
    ax.tick_params(labelsize=7)


def plot_trajectory_3d(series: Series, path: str | os.PathLike[str], *, dpi: int = DPI) -> Path:
    """3D ECI trajectory [km] coloured by time, Earth wireframe, debris tracks, closest approaches.

    Reads ``t_s``, ``truth_state``; ``debris_state`` and ``distance_m`` when K > 0. Axes are
    equally scaled (a circle looks like a circle). Closest approach = the decision step with the
    smallest sampled distance to each object (the true TCA may fall between samples).
    """
    t_h = _time_h(series)
    n = t_h.size
    r_km = _float(series, "truth_state", (7,))[:, :3] / 1e3
    _check_len("truth_state", r_km, n)
    k_obj = _n_objects(series, n)
    deb_km = _debris_positions_km(series, n, k_obj) if k_obj else None

    fig = _new_figure((8.0, 7.0), layout=None)
    ax = fig.add_subplot(projection="3d")
    fig.subplots_adjust(left=0.0, right=0.88, bottom=0.02, top=0.93)
    _draw_earth(ax)
    ok = np.all(np.isfinite(r_km), axis=1) & np.isfinite(t_h)
    _draw_own_track(fig, ax, r_km, t_h, ok)
    if deb_km is not None:
        _draw_debris_tracks(ax, deb_km, _float(series, "distance_m"), r_km, t_h, ok)
    _equal_axes_km(ax, r_km[ok], deb_km)
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    fig.suptitle(_title(series, "ECI trajectory"), fontsize=11)
    return _save(fig, path, dpi)


def _fmt_dist(d_m: float) -> str:
    return f"{d_m:.0f} m" if d_m < 10e3 else f"{d_m / 1e3:.1f} km"


def _thrust_column_labels(series_list: list[Series], labels: Sequence[str] | None) -> list[str]:
    """A column title per series: ``labels`` as given (checked), else each series' method."""
    if labels is None:
        labels = [_text(s, "method", f"method {i}") for i, s in enumerate(series_list)]
    labels = list(labels)
    if len(labels) != len(series_list):
        raise ValueError(f"labels has {len(labels)} entries; series_list has {len(series_list)}")
    return labels


def _thrust_column(s: Series, f_max_n: float) -> tuple[Any, ...]:
    """(t [h], filtered and nominal (or None) thrust (T, 3) [N], filter active (T,), tasks)."""
    t_h = _time_h(s)
    cmd = _float(s, "cmd_filtered", (3,)) * f_max_n
    _check_len("cmd_filtered", cmd, t_h.size)
    nominal = None
    if "cmd_nominal" in s:
        nominal = _float(s, "cmd_nominal", (3,)) * f_max_n
        _check_len("cmd_nominal", nominal, t_h.size)
    active = np.zeros(t_h.size, dtype=bool)
    if "filter_active" in s:
        fa = _array(s, "filter_active", ())
        _check_len("filter_active", fa, t_h.size)
        active = np.asarray(fa, dtype=bool)
    return t_h, cmd, nominal, active, _tasks(s)


def _mark_filter_changes(ax: Axes, t_h: Floats, changed: NDArray[np.bool_]) -> None:
    """Ticks along the panel's bottom at the steps where the filter changed this component."""
    from matplotlib.transforms import blended_transform_factory

    trans = blended_transform_factory(ax.transData, ax.transAxes)
    ax.plot(
        t_h[changed],
        np.full(int(changed.sum()), 0.03),
        "|",
        ms=5,
        mew=0.9,
        color="k",
        transform=trans,
        clip_on=False,
    )


def _draw_thrust_axis(
    ax: Axes,
    j: int,
    column: tuple[Any, ...],
    colours: dict[str, str],
    f_max_n: float,
) -> bool:
    """Component ``j`` of one column's thrust [N]; True when filter-change ticks were drawn."""
    t_h, cmd, nominal, active, tasks = column
    style = _line_style(t_h.size)
    _shade_tasks(ax, tasks, colours)
    ax.axhline(0.0, color="0.3", lw=0.5)
    if nominal is not None:
        ax.plot(
            t_h, nominal[:, j], drawstyle="steps-post", color="0.55", lw=0.7, alpha=0.8, **style
        )
    ax.plot(t_h, cmd[:, j], drawstyle="steps-post", color=_AXIS_COLOURS[j], lw=1.1, **style)
    changed = active.copy()
    if nominal is not None:
        diff = np.abs(cmd[:, j] - nominal[:, j])
        changed &= ~(diff <= 1e-9 * f_max_n)  # NaN counts as changed
    drew_ticks = bool(np.any(changed))
    if drew_ticks:
        _mark_filter_changes(ax, t_h, changed)
    ax.set_ylim(-1.08 * f_max_n, 1.08 * f_max_n)
    ax.grid(alpha=0.25, lw=0.5)
    return drew_ticks


def _thrust_legend(
    fig: Figure, any_nominal: bool, any_active: bool, tasks: list[Any], colours: dict[str, str]
) -> None:
    from matplotlib.legend_handler import HandlerTuple
    from matplotlib.lines import Line2D

    handles: list[Any] = [
        tuple(Line2D([], [], color=col, lw=1.1) for col in _AXIS_COLOURS),
    ]
    names = ["filtered command (R, T, N)"]
    if any_nominal:
        handles.append(Line2D([], [], color="0.55", lw=0.7))
        names.append("nominal (policy, before filter)")
    if any_active:
        handles.append(Line2D([], [], color="k", ls="none", marker="|"))
        names.append("filter changed this axis")
    for patch in _task_handles(tasks, colours):
        handles.append(patch)
        names.append(patch.get_label())
    _legend_below(fig, handles, names, handler_map={tuple: HandlerTuple(ndivide=None)})


def plot_thrust_rtn(
    series_list: Sequence[Series] | Series,
    labels: Sequence[str] | None,
    path: str | os.PathLike[str],
    *,
    f_max_n: float = F_MAX_N,
    dpi: int = DPI,
) -> Path:
    """Figure 4.2 (a)-(c): filtered RTN thrust [N] vs time [h], one column per method.

    Rows are the radial, transverse and normal components of ``cmd_filtered * f_max_n`` (what
    the thrusters were asked for); the policy's ``cmd_nominal`` is drawn thin and grey beneath,
    the task windows are shaded, and ticks along the bottom of a panel mark the steps where the
    safety filter changed that component (``filter_active``).

    :param series_list: one series or several (e.g. learned and traditional) on the same scenario.
    :param labels: a column title per series; None takes each series' ``method``.
    :param f_max_n: thrust per axis for a command of 1 [N], > 0.
    """
    if isinstance(series_list, Mapping):
        series_list = [series_list]
    series_list = list(series_list)
    if not series_list:
        raise ValueError("series_list is empty; give at least one series")
    if not (np.isfinite(f_max_n) and f_max_n > 0):
        raise ValueError(f"f_max_n = {f_max_n}; must be a finite force > 0 N")
    labels = _thrust_column_labels(series_list, labels)
    columns = [_thrust_column(s, f_max_n) for s in series_list]

    n_col = len(columns)
    fig = _new_figure((min(5.2 * n_col, 16.0) + 0.8, 7.2))
    axes = fig.subplots(3, n_col, sharex=True, sharey="row", squeeze=False)
    colours: dict[str, str] = {}
    any_active = False
    all_tasks: list[tuple[str, float, float]] = []
    for c, column in enumerate(columns):
        t_h, tasks = column[0], column[4]
        all_tasks.extend(tasks)
        for j in range(3):
            ax = axes[j, c]
            any_active |= _draw_thrust_axis(ax, j, column, colours, f_max_n)
            if c == 0:
                ax.set_ylabel(f"{_AXIS_NAMES[j]} F [N]")
            _time_limits(ax, t_h, tasks)
        axes[0, c].set_title(labels[c], fontsize=10)
        axes[2, c].set_xlabel("time [h]")
        for j, letter in enumerate("abc"):
            ax = axes[j, c]
            ax.text(
                0.01, 0.97, f"({letter})", transform=ax.transAxes, fontsize=8, va="top", ha="left"
            )
    any_nominal = any(column[2] is not None for column in columns)
    _thrust_legend(fig, any_nominal, any_active, all_tasks, colours)
    fig.suptitle(f"RTN thrust, |F| ≤ {f_max_n:g} N per axis", fontsize=11)
    return _save(fig, path, dpi)


def plot_element_errors(
    series: Series,
    path: str | os.PathLike[str],
    *,
    a_tol_km: float = A_TOL_KM,
    inc_tol_deg: float = INC_TOL_DEG,
    dpi: int = DPI,
) -> Path:
    """Mean a error [km] and inclination error [deg] to the active target vs time [h].

    Errors are ``truth_mean - target`` (mean elements, docs/ARCHITECTURE.md); the tolerance band
    (+-``a_tol_km``, +-``inc_tol_deg``) is shaded. When the error reaches far beyond the band
    (a transfer) the y axis is symmetric-log with the band as its linear part, so both the
    transfer and the corridor stay readable.
    """
    for name, val in (("a_tol_km", a_tol_km), ("inc_tol_deg", inc_tol_deg)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} = {val}; must be finite and > 0")
    t_h = _time_h(series)
    n = t_h.size
    mean = _float(series, "truth_mean", (6,))
    _check_len("truth_mean", mean, n)
    target_a = _float(series, "target_a_m", ())
    target_i = _float(series, "target_inc_rad", ())
    _check_len("target_a_m", target_a, n)
    _check_len("target_inc_rad", target_i, n)
    tasks = _tasks(series)

    err_a = (mean[:, 0] - target_a) / 1e3
    err_i = np.degrees(mean[:, 3] - target_i)

    fig = _new_figure((8.0, 5.8))
    ax_a, ax_i = fig.subplots(2, 1, sharex=True)
    colours: dict[str, str] = {}
    style = _line_style(n)
    for ax, err, tol, unit, label in (
        (ax_a, err_a, a_tol_km, "km", "mean a error [km]"),
        (ax_i, err_i, inc_tol_deg, "deg", "inclination error [deg]"),
    ):
        _shade_tasks(ax, tasks, colours)
        ax.axhspan(
            -tol, tol, color="0.5", alpha=0.22, lw=0, zorder=0.6, label=f"tolerance ±{tol:g} {unit}"
        )
        ax.axhline(0.0, color="0.3", lw=0.5)
        ax.plot(t_h, err, color="k", lw=1.1, label="truth − target", **style)
        finite = err[np.isfinite(err)]
        peak = float(np.max(np.abs(finite))) if finite.size else 0.0
        if peak > 10.0 * tol:
            from matplotlib.ticker import FuncFormatter

            ax.set_yscale("symlog", linthresh=tol, linscale=0.6)
            ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
            label += " (symlog)"
        else:
            lim = max(1.6 * tol, 1.1 * peak)
            ax.set_ylim(-lim, lim)
        ax.set_ylabel(label)
        ax.grid(alpha=0.25, lw=0.5)
        _time_limits(ax, t_h, tasks)
        if not finite.size:
            _centre_note(ax, "no target active")
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax_i.set_xlabel("time [h]")
    _legend_below(fig, _task_handles(tasks, colours))
    fig.suptitle(_title(series, "Mean-element errors to the active target"), fontsize=11)
    return _save(fig, path, dpi)


def closest_approaches(series: Series) -> list[tuple[float, float] | None]:
    """Per object, (time [s], distance [m]) of its closest approach; None if never visible.

    The distance is the minimum of the loop's ``min_distance_step_m`` (the closest approach
    inside each decision interval, by cubic Hermite interpolation), the number metrics.json
    reports as ``min_distance_m``. A crossing object moves kilometres per decision, so the
    sampled ``distance_m`` can be tens of km where the true pass was 3 km. Series without
    ``min_distance_step_m`` (older files) fall back to the sampled minimum. The time inside the
    interval is the straight-line closest point of the relative motion from ``truth_state`` and
    ``debris_state`` (the interval start when those are missing).
    """
    t = _float(series, "t_s", ()).reshape(-1)
    n = t.size
    k_obj = _n_objects(series, n)
    sampled = _float(series, "distance_m").reshape(n, k_obj)
    between = sampled
    if "min_distance_step_m" in series:
        between = _float(series, "min_distance_step_m")
        if between.shape != sampled.shape:
            raise ValueError(
                f"series['min_distance_step_m'] has shape {between.shape}; expected "
                f"{sampled.shape} like distance_m"
            )
    have_states = "truth_state" in series and "debris_state" in series
    out: list[tuple[float, float] | None] = []
    for k in range(k_obj):
        d = np.where(np.isfinite(between[:, k]) & (between[:, k] > 0), between[:, k], np.inf)
        if not np.isfinite(d).any():
            out.append(None)
            continue
        i = int(np.argmin(d))
        t_star = float(t[i])
        # Strictly below both samples: the approach lies inside the interval i -> i + 1.
        if i + 1 < n and d[i] < min(sampled[i, k], sampled[i + 1, k]) and have_states:
            own = _float(series, "truth_state")[i : i + 2, :3]
            deb = _float(series, "debris_state")[i : i + 2, k, :3]
            p0, dp = deb[0] - own[0], (deb[1] - own[1]) - (deb[0] - own[0])
            if np.all(np.isfinite(p0)) and np.all(np.isfinite(dp)) and dp @ dp > 0:
                frac = float(np.clip(-(p0 @ dp) / (dp @ dp), 0.0, 1.0))
                t_star = float(t[i] + frac * (t[i + 1] - t[i]))
        out.append((t_star, float(d[i])))
    return out


def _d_safe_m(series: Series, k_obj: int) -> Floats:
    """(K,) keep-out radius [m] of each object, checked against distance_m's K."""
    d_safe = _float(series, "d_safe_m").reshape(-1)
    if d_safe.size != k_obj:
        raise ValueError(
            f"series['d_safe_m'] has {d_safe.size} entries; distance_m has K = {k_obj}"
        )
    return d_safe


def _mark_closest_approach(ax: Axes, approach: tuple[float, float], colour: str) -> float:
    """A triangle and a note at (t [s], d [m]); returns the distance [km]."""
    t_ca_h, d_ca_km = approach[0] / 3600.0, approach[1] / 1e3
    ax.plot(t_ca_h, d_ca_km, "v", color=colour, mec="k", mew=0.5, ms=7, zorder=5)
    ax.annotate(
        f"closest {_fmt_dist(approach[1])}\nt = {t_ca_h:.2f} h",
        (t_ca_h, d_ca_km),
        xytext=(10, 0),
        textcoords="offset points",
        fontsize=7,
        va="center",
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8},
    )
    return d_ca_km


def _draw_object_distances(
    ax: Axes,
    t_h: Floats,
    dist_km: Floats,
    d_safe_m: Floats,
    approaches: list[tuple[float, float] | None],
) -> list[float]:
    """Each visible object's distance [km] and d_safe; the closest approaches drawn [km]."""
    k_obj = dist_km.shape[1]
    d_safe_km = d_safe_m / 1e3
    style = _line_style(t_h.size)
    lows = []
    for k in range(k_obj):
        colour = _OBJECT_COLOURS[k % len(_OBJECT_COLOURS)]
        dk = dist_km[:, k]
        vis = np.isfinite(dk) & (dk > 0)
        label = f"object {k}" if k_obj <= 8 else None
        if not np.any(vis):
            continue
        ax.plot(t_h, np.where(vis, dk, np.nan), color=colour, lw=1.1, label=label, **style)
        if np.isfinite(d_safe_km[k]) and d_safe_km[k] > 0:
            ax.axhline(
                d_safe_km[k],
                color=colour,
                ls="--",
                lw=0.9,
                label=f"d_safe {k} = {_fmt_dist(d_safe_m[k])}" if label else None,
            )
        approach = approaches[k]
        if approach is not None:
            lows.append(_mark_closest_approach(ax, approach, colour))
    return lows


def plot_distances(series: Series, path: str | os.PathLike[str], *, dpi: int = DPI) -> Path:
    """Distance to each object [km, log] vs time [h], each d_safe dashed, the true closest
    approach (``closest_approaches``: between decisions, not the sampled minimum) marked.

    NaN (object not visible) leaves a gap. With K = 0 the figure says so instead of failing.
    """
    t_h = _time_h(series)
    k_obj = _n_objects(series, t_h.size)
    tasks = _tasks(series)
    fig = _new_figure((8.0, 4.8))
    ax = fig.add_subplot()
    colours: dict[str, str] = {}
    if k_obj == 0:
        _no_data(ax, "no debris objects in this episode")
        fig.suptitle(_title(series, "Distance to each object"), fontsize=11)
        return _save(fig, path, dpi)

    dist_km = _float(series, "distance_m") / 1e3
    d_safe = _d_safe_m(series, k_obj)
    _shade_tasks(ax, tasks, colours)
    visible = np.isfinite(dist_km) & (dist_km > 0)
    lows = _draw_object_distances(ax, t_h, dist_km, d_safe, closest_approaches(series))
    if np.any(visible):
        ax.set_yscale("log")
        d_safe_km = d_safe / 1e3
        lo = min([*lows, *(d_safe_km[np.isfinite(d_safe_km) & (d_safe_km > 0)])])
        hi = float(np.nanmax(np.where(visible, dist_km, np.nan)))
        ax.set_ylim(lo / 3.0, hi * 2.0)
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85, ncol=2)
    else:
        _centre_note(ax, "no object visible")
    ax.set_xlabel("time [h]")
    ax.set_ylabel("distance [km]")
    ax.grid(alpha=0.25, lw=0.5)
    ax.grid(alpha=0.08, lw=0.4, which="minor")
    _time_limits(ax, t_h, tasks)
    _legend_below(fig, _task_handles(tasks, colours))
    fig.suptitle(
        _title(series, "Distance to each object (at decisions; closest approach marked)"),
        fontsize=11,
    )
    return _save(fig, path, dpi)


def plot_estimation_errors(series: Series, path: str | os.PathLike[str], *, dpi: int = DPI) -> Path:
    """Navigation error |truth - estimate| of position [m] and velocity [m/s] with 3-sigma.

    The bound is 3 sqrt(sx^2 + sy^2 + sz^2) from ``est_sigma`` (the diagonal only: a consistent
    filter keeps the error norm under it most of the time, not always).
    """
    t_h = _time_h(series)
    n = t_h.size
    truth = _float(series, "truth_state", (7,))
    est = _float(series, "est_state", (7,))
    sigma = _float(series, "est_sigma", (6,))
    for name, arr in (("truth_state", truth), ("est_state", est), ("est_sigma", sigma)):
        _check_len(name, arr, n)
    err_r = np.linalg.norm(truth[:, :3] - est[:, :3], axis=1)
    err_v = np.linalg.norm(truth[:, 3:6] - est[:, 3:6], axis=1)
    bound_r = 3.0 * np.linalg.norm(sigma[:, :3], axis=1)
    bound_v = 3.0 * np.linalg.norm(sigma[:, 3:6], axis=1)
    tasks = _tasks(series)

    fig = _new_figure((8.0, 5.8))
    ax_r, ax_v = fig.subplots(2, 1, sharex=True)
    colours: dict[str, str] = {}
    style = _line_style(n)
    for ax, err, bound, label in (
        (ax_r, err_r, bound_r, "position error [m]"),
        (ax_v, err_v, bound_v, "velocity error [m/s]"),
    ):
        _shade_tasks(ax, tasks, colours)
        # Exact zeros cannot go on a log axis; they are gaps, not errors.
        err_p = np.where(err > 0, err, np.nan)
        bound_p = np.where(bound > 0, bound, np.nan)
        ax.plot(t_h, err_p, color="k", lw=1.0, label="|truth − estimate|", **style)
        ax.plot(t_h, bound_p, color="tab:red", lw=1.0, ls="--", label="3σ (RSS of axes)", **style)
        _positive_log_or_linear(ax, np.concatenate([err_p, bound_p]))
        ax.set_ylabel(label)
        ax.grid(alpha=0.25, lw=0.5, which="both")
        _time_limits(ax, t_h, tasks)
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax_v.set_xlabel("time [h]")
    _legend_below(fig, _task_handles(tasks, colours))
    fig.suptitle(_title(series, "Navigation error"), fontsize=11)
    return _save(fig, path, dpi)


def write_episode_figures(
    series: Series,
    out_dir: str | os.PathLike[str],
    comparison: Series | Mapping[str, Series] | None = None,
    *,
    f_max_n: float = F_MAX_N,
    dpi: int = DPI,
) -> list[Path]:
    """Write every episode figure into ``out_dir`` under the names in ``FIGURE_NAMES``.

    :param comparison: other methods for the thrust figure's extra columns: one series (titled by
        its ``method``) or a mapping column title -> series.
    :return: the paths written (distances.png is skipped when K = 0; estimation_errors.png when
        the series has no estimate).
    """
    out = Path(out_dir)
    written = [plot_trajectory_3d(series, out / FIGURE_NAMES["trajectory"], dpi=dpi)]

    thrust_series: list[Series] = [series]
    labels = [_text(series, "method", "this run")]
    if comparison is not None:
        if "t_s" in comparison:
            thrust_series.append(comparison)
            labels.append(_text(comparison, "method", "comparison"))
        else:
            for label, other in comparison.items():
                thrust_series.append(other)
                labels.append(str(label))
    written.append(
        plot_thrust_rtn(
            thrust_series, labels, out / FIGURE_NAMES["thrust"], f_max_n=f_max_n, dpi=dpi
        )
    )
    written.append(plot_element_errors(series, out / FIGURE_NAMES["elements"], dpi=dpi))
    if _n_objects(series, _time_h(series).size) > 0:
        written.append(plot_distances(series, out / FIGURE_NAMES["distances"], dpi=dpi))
    if all(k in series for k in ("est_state", "est_sigma")):
        written.append(plot_estimation_errors(series, out / FIGURE_NAMES["estimation"], dpi=dpi))
    return written
