"""Example registered layer: a no-fly zone, a vertical cylinder the UAV must not enter.

Frames as in :mod:`uav_subsume_env.guidance.layers` (NED, ``q_na`` the composite of
the layers below). Placed above the collision layers
(``("waypoint", "collision", "uav", "nofly", "ground", "wind")``, scenario
``nofly``): whatever the layers below ask, while the direction they ask for would
cross the cylinder (inflated by ``margin``), this layer turns it, in the horizontal
plane and keeping its flight-path angle, onto the tangent of the inflated circle on
the side it already passes (Lemma 2's construction for a circle); inside the margin
the tangent leans outward by up to ``standoff`` [rad]. It releases when the asked
direction no longer crosses the circle. Its rate is zero (the governor tracks the
turn). Memory: ``state[0]``, the side (+1 / -1, 0: inactive).
"""

from __future__ import annotations

import math

from uav_subsume_env.guidance.layers import turn_to_k
from uav_subsume_env.rotations import quat_rotate_k

#: parameter names and defaults [m, m, m, m, m, rad] (``params`` order)
PARAMS = {
    "north": 0.0,  # centre N [m]
    "east": 4800.0,  # centre E [m]
    "radius": 200.0,  # the zone [m]
    "margin": 40.0,  # kept outside the zone [m]
    "range": 600.0,  # acts within this distance of the inflated circle [m]
    "standoff": math.radians(45.0),  # outward lean at the zone's edge [rad]
}
_N, _E, _R, _M, _RANGE, _STANDOFF = range(6)
STATE_SIZE = 1


def no_fly_zone(view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
    """No-fly zone: a vertical cylinder (centre, radius) kept out of."""
    rN = view.p_n[0] - params[_N]
    rE = view.p_n[1] - params[_E]
    d = math.sqrt(rN * rN + rE * rE)
    R = params[_R] + params[_M]  # the inflated circle
    # the direction asked by the layers below: x axis of frame a, R(q_na) e1 (w_out
    # as scratch; the rate is written last)
    w_out[0], w_out[1], w_out[2] = 1.0, 0.0, 0.0
    quat_rotate_k(view.q_na, w_out, w_out)
    h0, h1, h2 = w_out[0], w_out[1], w_out[2]
    hn = math.sqrt(h0 * h0 + h1 * h1)
    if d > R + params[_RANGE] or hn < 1e-6 or d < 1e-6:
        state[0] = 0.0
        return 0.0
    u0, u1 = h0 / hn, h1 / hn  # asked course
    e0, e1 = rN / d, rE / d  # outward radial
    ahead = -(u0 * e0 + u1 * e1)  # > 0: the course closes on the centre
    miss = abs(rN * u1 - rE * u0)  # distance of the course line from the centre
    if not (d < R or (ahead > 0.0 and miss < R)):
        state[0] = 0.0
        return 0.0
    if state[0] == 0.0:  # the side the asked course already passes on
        # u = Rot(phi) (-e) has (e x u)_z = -sin(phi): the side s = sign(phi)
        state[0] = -1.0 if e0 * u1 - e1 * u0 > 0.0 else 1.0
    s = state[0]
    if d > R:  # tangent to the inflated circle: -e turned by s asin(R / d)
        a = s * math.asin(R / d)
    else:  # on the circle's tangent, leaning out inside the margin
        lean = params[_STANDOFF] * min(1.0, (R - d) / max(params[_M], 1e-9))
        a = s * (0.5 * math.pi + lean)
    ca, sa = math.cos(a), math.sin(a)
    t0 = -(ca * e0 - sa * e1)
    t1 = -(sa * e0 + ca * e1)
    gamma = math.atan2(-h2, hn)  # keep the asked flight-path angle
    cg = math.cos(gamma)
    w_out[0] = t0 * cg  # w_out as scratch for the direction, then the rate
    w_out[1] = t1 * cg
    w_out[2] = -math.sin(gamma)
    turn_to_k(view.q_na, w_out, q_out)
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0
