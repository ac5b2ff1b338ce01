"""Animation of one episode: a moving top view (GIF via Pillow, MP4 via ffmpeg).

The frame shows the buildings, waypoints, each UAV's recent trail and its position
(a triangle pointing along its ground track), with the time and the active tasks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import (
    _draw_buildings,
    _flying_until,
    _map_figsize,
    _map_limits,
    _plt,
    _set_map_limits,
    _waypoints,
    uav_colors,
)
from .record import COLLISION_NAMES, EpisodeRecord

__all__ = ["animate_episode", "mp4_available"]


def mp4_available() -> bool:
    """Whether matplotlib finds an ffmpeg executable for MP4 output."""
    _plt()
    from matplotlib import animation

    return animation.writers.is_available("ffmpeg")


def animate_episode(
    rec: EpisodeRecord,
    path: str | Path,
    fps: int = 15,
    max_frames: int = 150,
    trail_s: float = 25.0,
    dpi: int = 80,
) -> Path:
    """Write an animated top view of ``rec``.

    Args:
        rec: the episode.
        path: output file; ``.gif`` (Pillow) or ``.mp4`` (ffmpeg, which must exist).
        fps: frames per second of the file.
        max_frames: at most this many frames, evenly spaced in time.
        trail_s: length of the drawn trail, s.
        dpi: resolution.

    Returns:
        The written path.

    Raises:
        ValueError: unknown suffix, or ``.mp4`` without ffmpeg.
    """
    plt = _plt()
    from matplotlib import animation

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not mp4_available():
            raise ValueError("MP4 needs ffmpeg on the PATH; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps, bitrate=1800)
    else:
        raise ValueError(f"animation must be .gif or .mp4, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)

    T, U = rec.alive.shape
    frames = np.unique(np.linspace(0, T - 1, min(max_frames, T)).round().astype(int))
    last = _flying_until(rec)
    colors = uav_colors(U)
    t = rec.t
    sample_dt = float(np.median(np.diff(t))) if T > 1 else 1.0
    trail_n = max(2, int(round(trail_s / max(sample_dt, 1e-9))))

    xlim, ylim = _map_limits(rec, pad=0.03)
    w, h = _map_figsize(xlim, ylim, 8.0, extra_h=0.9)
    fig = plt.figure(figsize=(w, h), constrained_layout=True)
    gs = fig.add_gridspec(2, 1, height_ratios=(h - 0.9, 0.9))
    ax = fig.add_subplot(gs[0])
    ax_txt = fig.add_subplot(gs[1])
    ax_txt.axis("off")
    _draw_buildings(ax, rec)
    for j, wp in enumerate(_waypoints(rec)):
        ax.plot(
            wp[1],
            wp[0],
            "o",
            ms=12,
            mfc="none",
            mec="k",
            mew=1.5,
            label="waypoints" if j == 0 else None,
        )
    _set_map_limits(ax, xlim, ylim)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.grid(alpha=0.25)
    trails = [ax.plot([], [], color=colors[u], lw=1.4)[0] for u in range(U)]
    heads = [
        ax.plot(
            [], [], marker=(3, 0, 0), ms=9, color=colors[u], mec="k", mew=0.5, ls="none"
        )[0]
        for u in range(U)
    ]
    ncol = min(U, 7)
    status = [
        ax_txt.text(
            (u % ncol + 0.5) / ncol,
            0.75 - 0.5 * (u // ncol),
            "",
            transform=ax_txt.transAxes,
            ha="center",
            va="center",
            fontsize=7.5,
            color=colors[u],
        )
        for u in range(U)
    ]
    title = f"{rec.scenario or 'episode'}" + (
        f" (seed {rec.seed})" if rec.seed is not None else ""
    )
    head = ax.set_title(title, fontsize=10)

    def draw(k: int) -> None:
        head.set_text(f"{title}   t = {t[k] - t[0]:5.1f} s")
        for u in range(U):
            kk = min(k, last[u])
            p = rec.p_n[max(0, kk - trail_n) : kk + 1, u]
            trails[u].set_data(p[:, 1], p[:, 0])
            d = rec.p_n[kk, u] - rec.p_n[max(0, kk - 1), u]
            if kk == 0 or not np.any(d[:2]):
                d = rec.p_n[min(kk + 1, T - 1), u] - rec.p_n[kk, u]
            ang = np.degrees(np.arctan2(d[0], d[1])) - 90.0  # marker points up at 0
            heads[u].set_marker((3, 0, ang))
            heads[u].set_data([p[-1, 1]], [p[-1, 0]])
            if k > last[u]:
                kind = int(rec.collision_kind[-1, u])
                state = (
                    f"crash: {COLLISION_NAMES.get(kind, kind)}" if kind else "arrived"
                )
                heads[u].set_alpha(0.45)
            else:
                on = [n for n, a in zip(rec.layers, rec.activity[k, u]) if a]
                state = "\n".join(o for o in on if o not in ("wind", "waypoint"))
                state = state or "waypoint"
                heads[u].set_alpha(1.0)
            alt = -rec.p_n[kk, u, 2]
            status[u].set_text(f"{rec.agents[u]}  {alt:.0f} m\n{state}")

    # One draw per frame: lay out once, then freeze the layout and grab frames
    # with the writer directly (FuncAnimation would draw each frame twice).
    draw(int(frames[-1]))
    fig.canvas.draw()
    fig.set_layout_engine("none")
    with writer.saving(fig, str(path), dpi):
        for k in frames:
            draw(int(k))
            writer.grab_frame()
    plt.close(fig)
    return path
