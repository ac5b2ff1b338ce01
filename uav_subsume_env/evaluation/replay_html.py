"""An interactive 3-D replay of one episode as a single, self-contained HTML page.

:func:`write_html_replay` writes a page that a browser opens offline: the episode's
data, the viewer's code and styles and the 3-D library (a subset of three.js, MIT,
vendored in ``static/``) are all inline, and the page's Content-Security-Policy lets
it fetch nothing. It shows the buildings (extruded footprints from the ground to
their roof altitude) and the ground, each UAV's path coloured by the highest-priority
active guidance layer at each sample (the colours of :func:`~.figures.plot_activity`),
waypoints, start points and collisions, with play/pause, a time slider, a per-UAV
activity timeline and, at the cursor time, each UAV's closest-UAV distance, wall
clearance, AGL and airspeed. The camera orbits (drag), pans (right-drag) and zooms
(wheel).

Frames and units are those of :class:`~.record.EpisodeRecord` (NED metres, seconds);
the page draws x = East, y = altitude above the ground level, z = South.
"""

from __future__ import annotations

import html
import json
import math
import re
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_write_text

from .figures import _BUILDING_EDGE, _BUILDING_FACE, uav_colors
from .metrics import SAFETY_LIMITS, episode_metrics
from .record import COLLISION_NAMES, EpisodeRecord

__all__ = ["OVERLAY_LAYERS", "replay_payload", "write_html_replay"]

#: Layers composed on top of every task (not steering tasks of their own): the
#: path colour is the highest *other* active layer; their share is given in the legend.
OVERLAY_LAYERS: tuple[str, ...] = ("wind",)

_NONE_COLOR = "#7d8794"
_SPEEDS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
_STATIC = ("three.replay.min.js", "replay.js", "replay.css")


@cache
def _static(name: str) -> str:
    """The text of a packaged file under ``static/``."""
    return (resources.files(__package__) / "static" / name).read_text(encoding="utf-8")


def _hex(rgba: Any) -> str:
    from matplotlib.colors import to_hex

    return to_hex(rgba, keep_alpha=False)


def _layer_colors(n: int) -> list[str]:
    """(n,) hex colours of layers 0..n-1: Set2 by index, as in ``plot_activity``."""
    from matplotlib import colormaps

    cmap = colormaps["Set2"]
    return [_hex(cmap(i)) for i in range(n)]


def _uav_colors(n: int) -> list[str]:
    """(n,) hex colours of the UAVs, as in the other figures (``uav_colors``)."""
    return [_hex(c) for c in uav_colors(n)]


def _first(mask: np.ndarray) -> np.ndarray:
    """(U,) first index where the (T, U) ``mask`` holds, -1 where never."""
    any_ = mask.any(axis=0)
    return np.where(any_, mask.argmax(axis=0), -1)


def _keep_indices(rec: EpisodeRecord, max_samples: int) -> np.ndarray:
    """Sorted sample indices to keep: evenly spaced in index, plus every event.

    Events (always kept, so their times and positions are exact): the first and last
    samples and, per UAV, its first non-alive, collision and arrival samples. At most
    ``max(max_samples, n_events)`` indices.
    """
    T = len(rec.t)
    if T <= max_samples:
        return np.arange(T)
    ev = {0, T - 1}
    for m in (~rec.alive, rec.collision_kind != 0, rec.arrived):
        ev.update(int(k) for k in _first(m) if k >= 0)
    n_base = max(max_samples - len(ev), 2)
    base = np.round(np.linspace(0, T - 1, n_base)).astype(np.int64)
    return np.union1d(base, np.fromiter(ev, np.int64))


def _fold(
    x: np.ndarray, alive: np.ndarray, idx: np.ndarray, op: np.ufunc, fill: float
) -> np.ndarray:
    """Reduce ``x`` (T, U) over each kept interval ``(idx[j-1], idx[j]]`` with ``op``
    (a ufunc such as ``np.fmin``), over the samples where the UAV was alive and the
    kept sample itself; returns (len(idx), U)."""
    masked = np.where(alive, x, fill)
    starts = np.concatenate([[0], idx[:-1] + 1])
    return op(op.reduceat(masked, starts, axis=0), x[idx])


def _top_layer(rec: EpisodeRecord) -> tuple[np.ndarray, list[int]]:
    """(T, U) int index of the highest-priority active colouring layer (-1: none),
    and the colouring layers' indices (``rec.layers`` without the overlays)."""
    col = [i for i, n in enumerate(rec.layers) if n not in OVERLAY_LAYERS]
    T, U = rec.alive.shape
    if not col:
        return np.full((T, U), -1, np.int64), col
    act = rec.activity[:, :, col]
    code = np.where(act, np.asarray(col)[None, None, :], -1).max(axis=2)
    return code.astype(np.int64), col


def _last_flown(rec: EpisodeRecord) -> np.ndarray:
    """(U,) index of each UAV's last flown sample (its crash/arrival sample)."""
    first_dead = _first(~rec.alive)
    return np.where(first_dead >= 0, first_dead, len(rec.t) - 1)


def _num_list(a: np.ndarray, digits: int = 1) -> list[float | None]:
    """Rounded list with ``None`` (JSON null) for non-finite values."""
    a = np.asarray(a, dtype=np.float64)
    out = np.round(a, digits).tolist()
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a.ravel()))
        flat = np.asarray(out, dtype=object).ravel()
        flat[bad] = None
        out = flat.tolist()
    return out


def _shares(rec: EpisodeRecord, code: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(L + 1,) percent of the flown UAV-time with each top layer (last: none)."""
    L = len(rec.layers)
    dt = np.diff(rec.t)
    tot = np.zeros(L + 1)
    for u in range(rec.n_uavs):
        c = code[1 : last[u] + 1, u]
        w = dt[: last[u]]
        tot += np.bincount(np.where(c < 0, L, c), weights=w, minlength=L + 1)
    s = tot.sum()
    return 100.0 * tot / s if s > 0 else tot


def _ordered_waypoints(rec: EpisodeRecord) -> list[dict[str, Any]]:
    """Distinct waypoints in order of first appearance, with a goal flag."""
    w = rec.waypoints_n
    if w.size == 0:
        return []
    w = w.reshape(-1, w.shape[-2], 3) if w.ndim == 3 else w[None]
    seen: dict[tuple[float, ...], bool] = {}
    for per_uav in w:
        for j, p in enumerate(per_uav):
            key = tuple(np.round(p, 3).tolist())
            seen[key] = seen.get(key, False) or j == len(per_uav) - 1
    return [
        {"p": [round(k[1], 1), round(k[0], 1), round(-k[2], 1)], "goal": goal}
        for k, goal in seen.items()
    ]


def replay_payload(
    record: EpisodeRecord, max_samples: int | None = None
) -> dict[str, Any]:
    """The JSON-able data that the replay page draws.

    Args:
        record: the episode.
        max_samples: keep at most about this many samples (evenly spaced, plus the
            crash and arrival samples); ``None``: ``min(2000, max(300, 24000 // U))``.
            Between kept samples the distances and AGL are folded to their minimum and
            the path colour to the highest layer active meanwhile, so a short
            avoidance or close approach stays visible.

    Returns:
        A dict; positions are ``[E, N, h]`` triples, metres rounded to 0.1 m.

    Raises:
        ValueError: ``max_samples < 2``.
    """
    rec = record
    U = rec.n_uavs
    if max_samples is None:
        max_samples = min(2000, max(300, 24000 // max(U, 1)))
    if int(max_samples) < 2:
        raise ValueError(f"max_samples must be >= 2, got {max_samples}")
    idx = _keep_indices(rec, int(max_samples))
    code_full, col = _top_layer(rec)
    last_full = _last_flown(rec)
    alive = rec.alive
    code = _fold(code_full, alive, idx, np.maximum, -1)
    du = _fold(rec.uav_distance, alive, idx, np.fmin, np.inf)
    dw = _fold(rec.wall_clearance, alive, idx, np.fmin, np.inf)
    agl = _fold(rec.agl, alive, idx, np.fmin, np.inf)
    p = rec.p_n[idx]
    va = rec.Va[idx]
    pos = {int(k): j for j, k in enumerate(idx)}
    kind_first = _first(rec.collision_kind != 0)

    uavs, collisions = [], []
    for u in range(U):
        enu = np.column_stack([p[:, u, 1], p[:, u, 0], -p[:, u, 2]])
        kind = int(rec.collision_kind[-1, u])
        end = "crash" if kind else ("arrived" if rec.arrived[-1, u] else "flying")
        last = pos[int(last_full[u])]
        uavs.append(
            {
                "p": _num_list(enu.ravel()),
                "du": _num_list(du[:, u]),
                "dw": _num_list(dw[:, u]),
                "agl": _num_list(agl[:, u]),
                "va": _num_list(va[:, u]),
                "code": code[:, u].astype(int).tolist(),
                "last": int(last),
                "end": end,
                "endName": COLLISION_NAMES.get(kind, str(kind)) if kind else "",
            }
        )
        if kind_first[u] >= 0:
            k = int(kind_first[u])
            q = rec.p_n[k, u]
            collisions.append(
                {
                    "uav": u,
                    "j": pos[k],
                    "t": round(float(rec.t[k]), 2),
                    "kind": int(rec.collision_kind[k, u]),
                    "name": COLLISION_NAMES.get(int(rec.collision_kind[k, u]), "?"),
                    "p": [round(float(q[1]), 1), round(float(q[0]), 1), -float(q[2])],
                }
            )

    # extent of everything drawn: [E_min, E_max, N_min, N_max, h_max]
    pts = [rec.p_n[:, :, :2].reshape(-1, 2)]
    if rec.footprints:
        pts.append(np.concatenate(rec.footprints))
    if rec.waypoints_n.size:
        pts.append(rec.waypoints_n.reshape(-1, 3)[:, :2])
    ne = np.concatenate(pts)
    ne = ne[np.isfinite(ne).all(axis=1)]
    hs = [-rec.p_n[:, :, 2].ravel(), rec.tops, -rec.waypoints_n.reshape(-1, 3)[:, 2]]
    h_all = np.concatenate(hs)
    h_max = float(np.nanmax(h_all)) if np.isfinite(h_all).any() else 1.0
    flying = alive & np.isfinite(rec.agl)
    ground = (
        float(np.median((-rec.p_n[:, :, 2] - rec.agl)[flying])) if flying.any() else 0.0
    )
    ground = round(ground) if abs(ground - round(ground)) < 0.5 else round(ground, 1)
    h_fly = -rec.p_n[:, :, 2][alive]
    mean_alt = float(h_fly.mean()) if h_fly.size else ground

    shares = _shares(rec, code_full, last_full)
    L = len(rec.layers)
    overlay = [i for i, n in enumerate(rec.layers) if n in OVERLAY_LAYERS]
    notes = []
    for i in overlay:
        on = np.zeros(U)
        tot = np.zeros(U)
        dt = np.diff(rec.t)
        for u in range(U):
            w = dt[: last_full[u]]
            on[u] = (w * rec.activity[1 : last_full[u] + 1, u, i]).sum()
            tot[u] = w.sum()
        frac = 100.0 * on.sum() / tot.sum() if tot.sum() > 0 else 0.0
        notes.append(
            f"{rec.layers[i]}: active {frac:.0f} % of the flight (composed on top of "
            "every task; not a path colour)"
        )
    duration = float(rec.t[-1] - rec.t[0])
    speed = min(_SPEEDS, key=lambda s: abs(math.log(max(duration, 1e-3) / 30.0 / s)))
    return {
        "t": _num_list(rec.t[idx], 3),
        "layers": list(rec.layers),
        "layerColors": _layer_colors(L),
        "colorLayers": sorted(col, reverse=True),
        "layerShare": [round(float(s), 1) for s in shares[:L]],
        "noneShare": round(float(shares[L]), 1),
        "noneColor": _NONE_COLOR,
        "overlayNote": "; ".join(notes),
        "agents": list(rec.agents),
        "uavColors": _uav_colors(U),
        "uavs": uavs,
        "collisions": collisions,
        "waypoints": _ordered_waypoints(rec),
        "buildings": [
            {
                "fp": _num_list(np.column_stack([f[:, 1], f[:, 0]]).ravel()),
                "top": round(float(rec.tops[i]) if i < len(rec.tops) else 0.0, 2),
            }
            for i, f in enumerate(rec.footprints)
            if len(f) >= 3
        ],
        "buildingColors": {"face": _BUILDING_FACE, "edge": _BUILDING_EDGE},
        "extent": [
            round(float(ne[:, 1].min()), 1),
            round(float(ne[:, 1].max()), 1),
            round(float(ne[:, 0].min()), 1),
            round(float(ne[:, 0].max()), 1),
            round(h_max, 1),
        ],
        "center": [
            round(float(ne[:, 1].min() + ne[:, 1].max()) / 2, 1),
            round(float(ne[:, 0].min() + ne[:, 0].max()) / 2, 1),
        ],
        "ground": ground,
        "meanAlt": round(mean_alt, 1),
        "defaultSpeed": speed,
        "limits": {
            "uav_distance": SAFETY_LIMITS.uav_distance,
            "wall_clearance": SAFETY_LIMITS.wall_clearance,
            "agl": SAFETY_LIMITS.agl,
        },
        "decimation": {"recorded": len(rec.t), "kept": len(idx)},
    }


def _outcome_html(rec: EpisodeRecord) -> str:
    """One line: success, arrivals, collisions and the closest approaches."""
    m = episode_metrics(rec)
    arrived = sum(u.reached for u in m.uavs)
    n_col = int((rec.collision_kind[-1] != 0).sum())
    verdict = '<b class="ok">success</b>' if m.success else '<b class="bad">failure</b>'
    col = "no collision" if n_col == 0 else f"{n_col} collision{'s' * (n_col > 1)}"

    def dist(x: float) -> str:
        return f"{x:.1f} m" if math.isfinite(x) else "\u2013"

    return (
        f"{verdict}: {arrived}/{len(m.uavs)} arrived, {col}<br>"
        f"closest UAV {dist(m.min_uav_distance)}, closest wall "
        f"{dist(m.min_wall_clearance)}, lowest AGL {dist(m.min_agl)}"
    )


_CSP = (
    "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
    "img-src data: blob:; connect-src 'none'; form-action 'none'; base-uri 'none'"
)

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta http-equiv="Content-Security-Policy" content="{csp}">
<meta name="generator" content="uav_subsume_env.evaluation.replay_html">
<title>{title}</title>
<style>
{css}
</style>
</head>
<body>
<div id="view"></div>
<div id="labels"></div>
<div id="info" class="panel">
  <h1>{title}</h1>
  <div class="sub">{subtitle}</div>
  <div class="outcome">{outcome}</div>
  <div id="legend"></div>
  <div id="help">drag: orbit &middot; right-drag: pan &middot; wheel: zoom &middot;
  click a UAV's row: follow it &middot; space: play/pause &middot; &larr;/&rarr;: step
  &middot; h: panels</div>
</div>
<div id="readout" class="panel">
  <div class="hd"><span class="lbl">at the cursor (minima since the previous
  sample)</span><span class="t" id="readout-t"></span></div>
  <table>
    <thead><tr><th>UAV</th><th>task</th><th>closest UAV [m]</th><th>wall [m]</th>
    <th>AGL [m]</th><th>V<sub>a</sub> [m/s]</th></tr></thead>
    <tbody id="readout-body"></tbody>
  </table>
</div>
<svg id="compass" viewBox="0 0 46 46" aria-label="north">
  <circle cx="23" cy="23" r="21" fill="rgba(14,20,29,0.8)"
    stroke="rgba(150,170,195,0.4)"/>
  <g id="compass-needle">
    <polygon points="23,5 28,23 18,23" fill="#ff6b6b"/>
    <polygon points="23,41 28,23 18,23" fill="#cfd8e3"/>
    <text x="23" y="14.5" font-size="8" text-anchor="middle" fill="#fff"
      font-weight="700">N</text>
  </g>
</svg>
<div id="controls" class="panel">
  <div class="bar">
    <button id="play" title="play (space)">&#9654;</button>
    <input type="range" id="slider" min="0" max="0" step="1" value="0"
      aria-label="time">
    <span id="clock"></span>
    <select id="speed" title="playback speed"></select>
    <button id="view-3d" title="fit the whole scene">3-D view</button>
    <button id="view-top" title="map view, north up">top view</button>
    <button id="color-by" title="colour paths by task or by UAV">colour: task</button>
    <button id="ghost" class="on" title="show the whole paths, dimmed">full paths
    </button>
    <button id="panels" class="on" title="show or hide the panels (h)">panels</button>
  </div>
  <canvas id="timeline" title="highest active task per UAV over time; click to seek">
  </canvas>
</div>
<div id="fatal" hidden></div>
<script type="application/json" id="replay-data">{data}</script>
<script>
{three}
</script>
<script>
{app}
</script>
</body>
</html>
"""


def _script_safe(text: str, *, json_text: bool = False) -> str:
    """Text that cannot close its inline ``<script>`` element early.

    JSON may escape every ``</`` (``<\\/`` is the same string); code only ``</script``
    (inside the string literals where it can occur, ``\\/`` is ``/``).
    """
    if json_text:
        return text.replace("</", "<\\/").replace("<!--", "<\\u0021--")
    return re.sub(r"</(script)", r"<\\/\1", text, flags=re.IGNORECASE)


def write_html_replay(
    record: EpisodeRecord,
    path: str | Path,
    *,
    title: str | None = None,
    max_samples: int | None = None,
) -> Path:
    """Write an interactive, self-contained 3-D replay of ``record`` to ``path``.

    Args:
        record: the episode (at least one sample; footprints and waypoints optional).
        path: the ``.html`` file to write; its folder must exist.
        title: page title (default: ``"<scenario> seed <seed>: 3-D replay"``).
        max_samples: keep at most about this many of the T samples (see
            :func:`replay_payload`; default ``min(2000, max(300, 24000 // U))``,
            which keeps a paper-run page of 7 UAVs near 1.1-1.4 MB).

    Returns:
        The written path.

    Raises:
        ValueError: not an :class:`EpisodeRecord`, a record without samples or UAVs,
            a suffix other than ``.html``/``.htm``, a missing folder, or
            ``max_samples < 2``.
    """
    if not isinstance(record, EpisodeRecord):
        raise ValueError(
            f"write_html_replay needs an EpisodeRecord, got {type(record).__name__}"
        )
    if len(record.t) == 0 or record.n_uavs == 0:
        raise ValueError(
            f"write_html_replay: the record has {len(record.t)} samples of "
            f"{record.n_uavs} UAVs; nothing to replay"
        )
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"replay page must be .html or .htm, got {path.name!r}")
    if not path.parent.is_dir():
        raise ValueError(
            f"folder {str(path.parent)!r} of the replay page does not exist"
        )
    data = replay_payload(record, max_samples)
    name = record.scenario or "episode"
    if title is None:
        title = f"{name} seed {record.seed}" if record.seed is not None else name
        title += ": 3-D replay"
    meta = record.meta or {}
    sub = [f"scenario {name}"]
    if record.seed is not None:
        sub.append(f"seed {record.seed}")
    if meta.get("policy"):
        sub.append(f"policy {meta['policy']}")
    sub.append(f"{record.n_uavs} UAV{'s' * (record.n_uavs != 1)}")
    sub.append(f"{record.t[-1] - record.t[0]:.1f} s")
    dec = data["decimation"]
    if dec["kept"] < dec["recorded"]:
        sub.append(f"{dec['kept']} of {dec['recorded']} samples")
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False)
    page = _PAGE.format(
        csp=_CSP,
        title=html.escape(title),
        subtitle=html.escape(" \u00b7 ".join(sub)),
        outcome=_outcome_html(record),
        css=_static("replay.css"),
        data=_script_safe(payload, json_text=True),
        three=_script_safe(_static("three.replay.min.js")),
        app=_script_safe(_static("replay.js")),
    )
    atomic_write_text(path, page)
    return path
