"""Example registered layer: formation keeping, a V behind a leader UAV.

Frames as in :mod:`uav_subsume_env.guidance.layers` (NED, ``q_na`` the composite of
the layers below). Placed below the collision layers
(``("waypoint", "formation", "collision", "uav", "ground", "wind")``, scenario
``formation``), so that avoidance still wins. UAV ``leader`` (an index in its env)
flies its waypoints; UAV k != leader holds the slot of rank r = ceil(j / 2)
(j = 1, 2, ... the followers in index order) on the right (j odd) or the left
(j even): ``r back`` metres behind and ``r side`` metres beside the leader, in the
leader's course frame, at its altitude. The layer turns the direction asked below
onto the point ``lookahead`` metres ahead of the slot along the leader's course
(pure pursuit of a moving slot; in the slot this is the leader's own course). The
airspeed is not changed (a layer is a rotation): an along-track error is closed only
where the leader turns. Once the leader has arrived the followers fly their own
waypoints. Rate zero; no memory.
"""

from __future__ import annotations

import math

from uav_subsume_env._jit import kernel
from uav_subsume_env.guidance.layers import turn_to_k

#: parameter names and defaults [-, m, m, m] (``params`` order)
PARAMS = {
    "leader": 0.0,  # index of the leader among the env's UAVs
    "back": 40.0,  # along-track spacing per rank [m]
    "side": 40.0,  # cross-track spacing per rank [m]
    "lookahead": 150.0,  # pursuit point ahead of the slot [m]
}
_LEADER, _BACK, _SIDE, _LOOK = range(4)
STATE_SIZE = 0


@kernel
def formation_slot_k(k, leader):
    """(rank r >= 1, side +1 right / -1 left) of UAV k's slot (k != leader): the
    followers numbered j = 1, 2, ... in index order, the leader skipped."""
    j = k + 1 if k < leader else k
    return (j + 1) // 2, 1.0 if j % 2 == 1 else -1.0


def slot_offset(k: int, leader: int, back: float, side: float) -> tuple[float, float]:
    """UAV k's slot in the leader's course frame: (ahead [m] (< 0: behind), right
    [m])."""
    r, s = formation_slot_k(k, leader)
    return -r * back, s * r * side


def formation(view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
    """Formation keeping: hold a V slot behind a leader UAV, below collision."""
    L = int(params[_LEADER])
    U = view.p_u_n.shape[0]
    k = view.uav
    if k == L or L < 0 or L >= U or view.arrived_u[L]:
        return 0.0  # the leader itself, none, or it has arrived: own waypoints
    rank, side = formation_slot_k(k, L)
    vN, vE = view.v_u_n[L, 0], view.v_u_n[L, 1]
    vh = math.sqrt(vN * vN + vE * vE)
    if vh < 1.0:
        return 0.0
    cN, cE = vN / vh, vE / vh  # leader's course; right of it: (-cE, cN)
    back = rank * params[_BACK] - params[_LOOK]  # the pursuit point's offset
    off_side = side * rank * params[_SIDE]
    w_out[0] = view.p_u_n[L, 0] - back * cN - off_side * cE - view.p_n[0]
    w_out[1] = view.p_u_n[L, 1] - back * cE + off_side * cN - view.p_n[1]
    w_out[2] = view.p_u_n[L, 2] - view.p_n[2]
    turn_to_k(view.q_na, w_out, q_out)  # w_out as scratch for the direction
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0
