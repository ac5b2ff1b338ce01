"""Top view like the paper's Fig. 2: buildings as filled footprints, waypoints as
circles, trajectories, current positions as triangles, one colour per UAV, a legend and
axes in metres (East right, North up). matplotlib is imported here only (Agg for
``rgb_array``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["draw_top_view", "top_view_rgb", "top_view_human", "close"]


def draw_top_view(
    ax: Any,
    world: Any,
    trajectories: NDArray[np.float64],
    waypoints: NDArray[np.float64],
    alive: NDArray[np.bool_] | None = None,
    crashed: NDArray[np.bool_] | None = None,
    names: Sequence[str] | None = None,
    title: str = "",
) -> None:
    """Draw the top view on a matplotlib axes.

    Args:
        ax: matplotlib ``Axes``.
        world: the ``UrbanMap``.
        trajectories: (T, n, 3) NED positions [m].
        waypoints: (n, W, 3) or (W, 3) waypoints [m].
        alive, crashed: (n,) bool; crashed UAVs end in an ``x``.
        names: n labels for the legend.
        title: axes title.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    T, n, _ = trajectories.shape
    colors = (
        plt.cm.tab10(np.arange(n) % 10)
        if n <= 10
        else plt.cm.turbo(np.linspace(0, 1, n))
    )
    for i in range(world.n_buildings):
        fp = np.asarray(world.footprint(i))  # (k, 2) as (N, E)
        ax.add_patch(
            MplPolygon(fp[:, ::-1], closed=True, fc="0.75", ec="0.35", lw=0.8, zorder=1)
        )
    wp = np.asarray(waypoints).reshape(-1, 3)
    uniq = np.unique(np.round(wp[:, :2], 3), axis=0)
    for k, (wn, we) in enumerate(uniq):
        ax.plot(
            we,
            wn,
            "o",
            mfc="none",
            mec="k",
            ms=10,
            mew=1.5,
            zorder=3,
            label="waypoint" if k == 0 else None,
        )
    show_legend = n <= 12
    for i in range(n):
        tr = trajectories[:, i]
        lab = (names[i] if names is not None else f"UAV {i}") if show_legend else None
        ax.plot(tr[:, 1], tr[:, 0], "-", color=colors[i], lw=1.3, zorder=2, label=lab)
        heading = 0.0
        if T > 1:
            d = tr[-1, :2] - tr[-2, :2]
            heading = float(np.degrees(np.arctan2(d[1], d[0])))
        marker = "x" if crashed is not None and crashed[i] else (3, 0, -heading)
        ax.plot(
            tr[-1, 1],
            tr[-1, 0],
            marker=marker,
            color=colors[i],
            ms=9,
            zorder=4,
            ls="none",
        )
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="upper left", fontsize=7, ncol=2 if n > 6 else 1, framealpha=0.8)


def top_view_rgb(width: int = 800, height: int = 600, dpi: int = 100, **kw: Any):
    """The top view as an (height, width, 3) uint8 array (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_top_view(ax, **kw)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img


def top_view_human(fig: Any, **kw: Any) -> Any:
    """Draw the top view in a pyplot window (created on first use); returns it."""
    import matplotlib
    import matplotlib.pyplot as plt

    if fig is None:
        fig = plt.figure(figsize=(8, 6), layout="constrained")
    fig.clf()
    draw_top_view(fig.add_subplot(1, 1, 1), **kw)
    fig.canvas.draw_idle()
    if matplotlib.get_backend().lower() != "agg":
        plt.pause(1e-3)
    return fig


def close(fig: Any) -> None:
    """Close a window made by :func:`top_view_human`."""
    import matplotlib.pyplot as plt

    plt.close(fig)
