"""Can a fixed-wing fly this geometry? A check from turn radius, climb and gaps.

Issue 13: the cities were built with streets narrower than the aircraft's turning
diameter and buildings too tall to climb over within the detection box, so the
baseline could not have avoided them. :func:`check_flyability` says, for a map, a
guidance config and the flight band of a scenario, which buildings the collision
layer can neither climb over (``building_climb``: the climb to roof + ``climb_margin``
at ``climb_gamma`` x ``climb_safety``, after ``climb_response`` s, within the box
length) nor turn around (the gap to the nearest other such building at least the
turning diameter 2 V^2 / a_lat plus twice ``r_clear``). Gaps are between footprint
bounding boxes (N-E, exact for the axis-aligned boxes of the paper and procedural
layouts, conservative for others). Units: metres, seconds; altitudes are up.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Flyability", "check_flyability", "climb_box_length"]


class Flyability(NamedTuple):
    """Result of :func:`check_flyability`.

    Attributes:
        flyable: every building in the flight band can be climbed over or turned
            around.
        reasons: one line per building that cannot (empty when flyable).
        turn_diameter: 2 V^2 / min(a_max, g tan mu_max) [m].
        h_low: the lowest altitude of the flight band [m].
        box_length: the detection box length checked against [m].
        climb_box_length: the box length that would let the layer climb over every
            building of the band [m] (inf when climbing is off).
    """

    flyable: bool
    reasons: tuple[str, ...]
    turn_diameter: float
    h_low: float
    box_length: float
    climb_box_length: float


def climb_box_length(guidance: Any, top: float, h_low: float) -> float:
    """Detection length [m] the collision layer needs to climb from ``h_low`` over a
    roof at ``top`` (altitudes up, m): V climb_response + need / (climb_safety
    tan(climb_gamma)); inf with ``building_climb`` off or ``paper_literal``."""
    g = guidance
    if not g.building_climb or g.paper_literal:
        return math.inf
    need = top + g.climb_margin - h_low
    if need <= 0.0:
        return 0.0
    return g.Vd * g.climb_response + need / (g.climb_safety * math.tan(g.climb_gamma))


def check_flyability(
    world: Any,
    guidance: Any,
    h_low: float,
    roof_margin: float = 10.0,
) -> Flyability:
    """Check a map against the aircraft and guidance (see the module docstring).

    Args:
        world: :class:`~uav_subsume_env.world.urban.UrbanMap`.
        guidance: :class:`~uav_subsume_env.guidance.GuidanceConfig`.
        h_low: lowest altitude the UAVs fly at [m] (e.g. the lowest start minus the
            altitude jitter, not below ``h_safe``).
        roof_margin: buildings count when their roof is above ``h_low`` minus this.
    """
    g = guidance
    a_lat = g.governor.turn_rate_limit_accel
    D = 2.0 * g.Vd**2 / a_lat
    L = float(g.box_length)
    m = world.arrays
    tops = np.asarray(m.tops, float)
    band = np.flatnonzero(tops > h_low - roof_margin)
    need_L = np.array([climb_box_length(g, float(tops[b]), h_low) for b in band])
    hard = band[need_L > L]  # neither climbed over nor (yet) shown turnable
    bbox = np.asarray(m.bbox, float)
    names = [getattr(b, "name", None) or f"#{i}" for i, b in enumerate(world.buildings)]
    reasons = []
    for b in hard:
        others = hard[hard != b]
        if len(others) == 0:
            continue
        lo, hi = bbox[b, 0:2], bbox[b, 2:4]
        olo, ohi = bbox[others, 0:2], bbox[others, 2:4]
        gap_ax = np.maximum(0.0, np.maximum(olo - hi, lo - ohi))
        gaps = np.hypot(gap_ax[:, 0], gap_ax[:, 1])
        k = int(np.argmin(gaps))
        if gaps[k] < D + 2.0 * g.r_clear:
            climb = climb_box_length(g, float(tops[b]), h_low)
            why = (
                f"needs {climb:.0f} m of detection box to climb over"
                if math.isfinite(climb)
                else "climbing over is off"
            )
            reasons.append(
                f"building {names[b]} (roof {tops[b]:.0f} m, flight band from "
                f"{h_low:.0f} m): {why} (box {L:.0f} m), and it stands "
                f"{gaps[k]:.0f} m from building {names[int(others[k])]}, less than "
                f"the turning diameter {D:.0f} m + 2 x {g.r_clear:.0f} m"
            )
    climb_all = float(need_L.max()) if len(need_L) else 0.0
    return Flyability(not reasons, tuple(reasons), D, float(h_low), L, climb_all)
