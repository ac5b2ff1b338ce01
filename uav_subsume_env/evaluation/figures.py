"""Figures of one episode: a top view like the paper's Fig. 2, time series like Fig. 3,
a 3-D view, and the task activity.

matplotlib is imported lazily with the Agg backend (no display needed). Every
``plot_*`` function takes an :class:`EpisodeRecord` and returns the matplotlib
``Figure``; :func:`save_figure` writes it as PNG and PDF. Axes are East (x) and North
(y) in metres for top views, so the picture is a map with north up; altitude is
``h = -p_D``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uav_subsume_env._atomic import atomic_path

from .metrics import SAFETY_LIMITS, SafetyLimits
from .record import COLLISION_NAMES, EpisodeRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "uav_colors",
    "plot_top_view",
    "plot_time_series",
    "plot_3d",
    "plot_activity",
    "save_figure",
    "render_figures",
]

_BUILDING_FACE = "#b9c0c9"
_BUILDING_EDGE = "#4a5361"
_EVENT_MARKERS = {"ground": "v", "building": "X", "uav": "*"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def uav_colors(n: int) -> list[Any]:
    """One distinct colour per UAV (tab10, then tab20 beyond 10)."""
    plt = _plt()
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _flying_until(rec: EpisodeRecord) -> np.ndarray:
    """(U,) index of the last sample each UAV flew (its crash/arrival sample)."""
    alive = rec.alive
    T = len(rec.t)
    last = np.full(rec.n_uavs, T - 1)
    for u in range(rec.n_uavs):
        dead = np.flatnonzero(~alive[:, u])
        if len(dead):
            last[u] = dead[0]
    return last


def _mask_after(rec: EpisodeRecord, x: np.ndarray) -> np.ndarray:
    """(T, U) copy of x, NaN after each UAV's last flown sample and where not finite."""
    x = np.array(x, dtype=np.float64)
    last = _flying_until(rec)
    idx = np.arange(len(rec.t))[:, None]
    x[idx > last[None, :]] = np.nan
    x[~np.isfinite(x)] = np.nan
    return x


def _end_labels(rec: EpisodeRecord) -> list[str]:
    out = []
    for u in range(rec.n_uavs):
        k = int(rec.collision_kind[-1, u])
        if k:
            out.append(f"crash: {COLLISION_NAMES.get(k, k)}")
        elif rec.arrived[-1, u]:
            out.append("arrived")
        else:
            out.append("flying")
    return out


def _draw_buildings(ax: Any, rec: EpisodeRecord, label: bool = True) -> None:
    from matplotlib.patches import Polygon as MplPolygon

    for i, fp in enumerate(rec.footprints):
        xy = np.column_stack([fp[:, 1], fp[:, 0]])  # (E, N)
        ax.add_patch(
            MplPolygon(
                xy,
                closed=True,
                facecolor=_BUILDING_FACE,
                edgecolor=_BUILDING_EDGE,
                lw=0.8,
                zorder=1,
                label="buildings (roof height)" if (label and i == 0) else None,
            )
        )
        if i < len(rec.tops) and len(rec.footprints) <= 60:
            ax.annotate(
                f"{rec.tops[i]:.0f} m",
                (xy[:, 0].mean(), xy[:, 1].max()),
                xytext=(0, 1.5),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=6.5,
                color="#2b3038",
                zorder=2,
            )


def _waypoints(rec: EpisodeRecord) -> np.ndarray:
    """(P, 3) distinct waypoints of the record."""
    w = rec.waypoints_n.reshape(-1, 3) if rec.waypoints_n.size else np.zeros((0, 3))
    if len(w) == 0:
        return w
    return np.unique(np.round(w, 6), axis=0)


def _map_limits(rec: EpisodeRecord, pad: float = 0.05) -> tuple[tuple, tuple]:
    """((E_min, E_max), (N_min, N_max)) covering paths, buildings and waypoints."""
    pts = [rec.p_n[:, :, :2].reshape(-1, 2)]
    if rec.footprints:
        pts.append(np.concatenate(rec.footprints))
    if rec.waypoints_n.size:
        pts.append(rec.waypoints_n.reshape(-1, 3)[:, :2])
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    span = hi - lo
    big = max(float(span.max()), 1.0)
    # at least 1/6 of the long side across, so a straight flight is not a sliver
    half = np.maximum(span / 2 + pad * big, big / 12)
    c = (lo + hi) / 2
    return (c[1] - half[1], c[1] + half[1]), (c[0] - half[0], c[0] + half[0])


def _set_map_limits(ax: Any, xlim: tuple, ylim: tuple) -> None:
    """Show at least ``xlim`` x ``ylim``; equal aspect widens whichever is short."""
    ax.update_datalim([(xlim[0], ylim[0]), (xlim[1], ylim[1])])
    ax.margins(0.0)
    ax.autoscale_view()


def _map_figsize(
    xlim: tuple, ylim: tuple, width: float, extra_h: float = 0.0
) -> tuple[float, float]:
    """Figure size for an equal-aspect map of ``width`` inches (plus margins)."""
    ratio = (ylim[1] - ylim[0]) / max(xlim[1] - xlim[0], 1e-9)
    return width, float(np.clip(width * ratio, 2.6, 8.0) + 1.1 + extra_h)


def plot_top_view(
    rec: EpisodeRecord,
    ax: Any = None,
    title: str | None = None,
    show_waypoints: bool = True,
) -> Figure:
    """Top view like the paper's Fig. 2: buildings, waypoints, paths, end points.

    Buildings are grey footprints labelled with their roof altitude, waypoints
    circles, paths one colour per UAV from a start dot, and final positions
    triangles; a cross marks a crash.
    """
    plt = _plt()
    fig = None
    xlim, ylim = _map_limits(rec)
    if ax is None:
        fig, ax = plt.subplots(
            figsize=_map_figsize(xlim, ylim, 8.5), constrained_layout=True
        )
        fig.set_figwidth(fig.get_figwidth() + 1.6)  # room for the legend
    else:
        fig = ax.figure
    colors = uav_colors(rec.n_uavs)
    _draw_buildings(ax, rec)
    last = _flying_until(rec)
    ends = _end_labels(rec)
    for u in range(rec.n_uavs):
        p = rec.p_n[: last[u] + 1, u]
        ax.plot(
            p[:, 1], p[:, 0], color=colors[u], lw=1.4, zorder=3, label=rec.agents[u]
        )
        ax.plot(p[0, 1], p[0, 0], "o", color=colors[u], ms=4, zorder=4)
        kind = ends[u].removeprefix("crash: ")
        marker = _EVENT_MARKERS.get(kind, "^")
        ax.plot(
            p[-1, 1],
            p[-1, 0],
            marker,
            color=colors[u],
            mec="k",
            mew=0.6,
            ms=9 if marker == "^" else 11,
            zorder=5,
        )
    if show_waypoints:
        for j, wp in enumerate(_waypoints(rec)):
            ax.plot(
                wp[1],
                wp[0],
                "o",
                ms=13,
                mfc="none",
                mec="k",
                mew=1.6,
                zorder=4,
                label="waypoints" if j == 0 else None,
            )
            ax.annotate(
                f"WP{j + 1}\n{abs(wp[2]):.0f} m alt.",
                (wp[1], wp[0]),
                xytext=(0, -12),
                textcoords="offset points",
                ha="center",
                va="top",
                fontsize=7.5,
            )
    # legend entries for the markers
    ax.plot([], [], "o", color="0.3", ms=4, label="start")
    ax.plot([], [], "^", color="0.3", mec="k", ms=8, label="final position")
    for kind in sorted(
        {e.removeprefix("crash: ") for e in ends if e.startswith("crash")}
    ):
        ax.plot(
            [],
            [],
            _EVENT_MARKERS.get(kind, "X"),
            color="0.3",
            mec="k",
            ms=10,
            label=f"crash ({kind})",
        )
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    _set_map_limits(ax, xlim, ylim)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.25)
    ax.set_title(title or _default_title(rec, "top view"))
    ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, framealpha=0.9
    )
    return fig


def _default_title(rec: EpisodeRecord, what: str) -> str:
    s = f"{rec.scenario or 'episode'}: {what}"
    if rec.seed is not None:
        s += f" (seed {rec.seed})"
    return s


def plot_time_series(
    rec: EpisodeRecord,
    limits: SafetyLimits = SAFETY_LIMITS,
    title: str | None = None,
) -> Figure:
    """Time series like the paper's Fig. 3.

    Top: centre distance to the closest UAV. Middle: distance to the closest
    obstacle (horizontal distance to the closest wall of a building taller than the
    UAV; gaps where none is). Bottom: altitude above the ground. Dashed lines show the
    5 m and 40 m goals; each UAV's curve stops at its arrival or crash.
    """
    plt = _plt()
    fig, axes = plt.subplots(
        3, 1, figsize=(9.5, 7.8), sharex=True, constrained_layout=True
    )
    colors = uav_colors(rec.n_uavs)
    t = rec.t
    panels = [
        (rec.uav_distance, "closest UAV [m]", limits.uav_distance, "log"),
        (rec.wall_clearance, "closest obstacle [m]", limits.wall_clearance, "log"),
        (rec.agl, "altitude AGL [m]", limits.agl, "linear"),
    ]
    for ax, (data, label, lim, scale) in zip(axes, panels):
        y = _mask_after(rec, data)
        if scale == "log":  # a penetration (<= 0) shows at the bottom of the axis
            y = np.where(y <= 0.0, 0.1, y)
        for u in range(rec.n_uavs):
            ax.plot(t, y[:, u], color=colors[u], lw=1.1, label=rec.agents[u])
        ax.axhline(lim, color="crimson", ls="--", lw=1.2, label=f"{lim:g} m goal")
        if scale == "log":
            finite = y[np.isfinite(y) & (y > 0)]
            if finite.size:
                ax.set_yscale("log")
                lo = min(lim, float(finite.min())) * 0.6
                hi = float(finite.max()) * 1.5
                ax.set_ylim(max(lo, 0.1), hi)
        else:
            ax.set_ylim(
                bottom=min(0.0, float(np.nanmin(y)) if np.isfinite(y).any() else 0)
            )
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both" if scale == "log" else "major")
    _altitude_zoom(axes[2], t, _mask_after(rec, rec.agl), colors, limits.agl)
    # crash markers
    for u in range(rec.n_uavs):
        k = np.flatnonzero(rec.collision_kind[:, u])
        if len(k):
            for ax in axes:
                ax.axvline(t[k[0]], color=colors[u], ls=":", lw=1.0)
    axes[-1].set_xlabel("time [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside right center",
        fontsize=8,
        title="dotted: crash" if rec.collision_kind.any() else None,
        title_fontsize=7.5,
    )
    fig.suptitle(title or _default_title(rec, "distances and altitude"))
    return fig


def _altitude_zoom(
    ax: Any, t: np.ndarray, agl: np.ndarray, colors: list, limit: float
) -> None:
    """An inset zooming on the lowest altitudes, when the curves span far more."""
    finite = agl[np.isfinite(agl)]
    if finite.size == 0 or float(finite.max()) < 4 * limit:
        return
    top = 3.0 * limit
    low = np.isfinite(agl) & (agl < top)
    if not low.any():
        return
    ins = ax.inset_axes((0.035, 0.38, 0.42, 0.56))
    for u in range(agl.shape[1]):
        ins.plot(t, agl[:, u], color=colors[u], lw=0.9)
    ins.axhline(limit, color="crimson", ls="--", lw=1.0)
    lo = min(float(finite.min()), limit)
    ins.set_ylim(max(0.0, lo - 8.0), top)
    k = np.flatnonzero(low.any(axis=1))
    ins.set_xlim(t[k[0]], t[k[-1]])
    ins.tick_params(labelsize=7)
    ins.set_title(f"zoom below {top:.0f} m", fontsize=7.5, pad=2)
    ins.grid(alpha=0.3)


def _prism_faces(fp: np.ndarray, base: float, top: float) -> list[np.ndarray]:
    """Side and roof faces (x=E, y=N, z=up) of an extruded footprint."""
    xy = np.column_stack([fp[:, 1], fp[:, 0]])
    k = len(xy)
    faces = []
    for i in range(k):
        a, b = xy[i], xy[(i + 1) % k]
        faces.append(
            np.array([[*a, base], [*b, base], [*b, top], [*a, top]], dtype=float)
        )
    faces.append(np.column_stack([xy, np.full(k, top)]))
    return faces


def plot_3d(
    rec: EpisodeRecord,
    title: str | None = None,
    elev: float = 28.0,
    azim: float = -125.0,
) -> Figure:
    """3-D view: buildings as prisms, paths, waypoints and final positions."""
    plt = _plt()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(10.0, 6.0), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    faces = []
    for i, fp in enumerate(rec.footprints):
        top = float(rec.tops[i]) if i < len(rec.tops) else 0.0
        faces += _prism_faces(fp, 0.0, top)
    if faces:
        ax.add_collection3d(
            Poly3DCollection(
                faces,
                facecolor=_BUILDING_FACE,
                edgecolor=_BUILDING_EDGE,
                linewidths=0.3,
                alpha=0.55,
            )
        )
    colors = uav_colors(rec.n_uavs)
    last = _flying_until(rec)
    for u in range(rec.n_uavs):
        p = rec.p_n[: last[u] + 1, u]
        ax.plot(
            p[:, 1], p[:, 0], -p[:, 2], color=colors[u], lw=1.3, label=rec.agents[u]
        )
        kind = int(rec.collision_kind[-1, u])
        marker = _EVENT_MARKERS.get(COLLISION_NAMES.get(kind, ""), "^") if kind else "^"
        ax.scatter(
            p[-1, 1],
            p[-1, 0],
            -p[-1, 2],
            marker=marker,
            color=colors[u],
            s=60,
            edgecolors="k",
            linewidths=0.5,
        )
    wps = _waypoints(rec)
    if len(wps):
        ax.scatter(
            wps[:, 1],
            wps[:, 0],
            -wps[:, 2],
            marker="o",
            s=70,
            facecolors="none",
            edgecolors="k",
            label="waypoints",
        )
    pts = [rec.p_n.reshape(-1, 3)]
    if len(wps):
        pts.append(wps)
    if rec.footprints:
        allfp = np.concatenate(rec.footprints)
        pts.append(np.column_stack([allfp, np.zeros(len(allfp))]))
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    ax.set_xlim(lo[1], hi[1])
    ax.set_ylim(lo[0], hi[0])
    h = -pts[:, 2]
    ax.set_zlim(
        0.0,
        max(float(h.max()), float(rec.tops.max()) if rec.tops.size else 0.0) * 1.05 + 1,
    )
    span = np.array([hi[1] - lo[1], hi[0] - lo[0], ax.get_zlim()[1]])
    span = np.maximum(span, 1.0)
    # keep horizontal axes at equal scale; stretch the vertical to stay readable
    ax.set_box_aspect(
        (span[0], max(span[1], 0.2 * span[0]), 0.3 * max(span[0], span[1])),
        zoom=1.15,
    )
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_zlabel("altitude [m]")
    ax.view_init(elev=elev, azim=azim)
    ax.legend(loc="upper left", fontsize=7.5)
    ax.set_title(title or _default_title(rec, "3-D view"))
    return fig


def plot_activity(rec: EpisodeRecord, title: str | None = None) -> Figure:
    """Which guidance layers were active, per UAV over time (a Gantt-like chart)."""
    plt = _plt()
    L = len(rec.layers)
    fig, ax = plt.subplots(
        figsize=(9.5, 0.9 + 0.42 * rec.n_uavs * max(L, 1) / 2), constrained_layout=True
    )
    layer_colors = plt.get_cmap("Set2")
    t = rec.t
    last = _flying_until(rec)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 1.0))
    height = 0.8 / max(L, 1)
    for u in range(rec.n_uavs):
        for li in range(L):
            on = rec.activity[: last[u] + 1, u, li]
            if not on.any():
                continue
            # runs of True -> (start, length)
            d = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
            starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
            spans = [(t[s], t[e - 1] + dt[e - 1] - t[s]) for s, e in zip(starts, ends)]
            y = u - 0.4 + li * height
            ax.broken_barh(spans, (y, height * 0.9), color=layer_colors(li))
    for li, name in enumerate(rec.layers):
        ax.plot([], [], lw=6, color=layer_colors(li), label=name)
    ax.set_yticks(range(rec.n_uavs), rec.agents)
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3, axis="x")
    ax.legend(
        loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=8, ncol=L, frameon=False
    )
    ax.set_title(title or _default_title(rec, "active guidance layers"), loc="left")
    return fig


def save_figure(
    fig: Figure,
    stem: str | Path,
    formats: Sequence[str] = ("png", "pdf"),
    dpi: int = 150,
) -> list[Path]:
    """Save ``fig`` as ``stem.<fmt>`` for each format and close it; returns paths."""
    plt = _plt()
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        p = stem.with_name(f"{stem.name}.{fmt}")
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
        paths.append(p)
    plt.close(fig)
    return paths


def render_figures(
    rec: EpisodeRecord,
    out_dir: str | Path,
    formats: Sequence[str] = ("png", "pdf"),
    prefix: str = "",
) -> dict[str, list[Path]]:
    """Write the top view, time series, 3-D view and activity chart of ``rec``.

    Returns:
        ``{"top_view": [...], "time_series": [...], "view_3d": [...],
        "activity": [...]}`` paths.
    """
    out = Path(out_dir)
    makers = {
        "top_view": plot_top_view,
        "time_series": plot_time_series,
        "view_3d": plot_3d,
        "activity": plot_activity,
    }
    return {
        name: save_figure(make(rec), out / f"{prefix}{name}", formats)
        for name, make in makers.items()
    }
