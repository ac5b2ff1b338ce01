"""Two example registered layers (issue 16), registered on import:

* ``"nofly"`` (:mod:`.nofly`): a vertical cylinder the UAV must not enter, placed
  above the collision layers (scenario ``nofly``);
* ``"formation"`` (:mod:`.formation`): a V behind a leader UAV, placed below the
  collision layers (scenario ``formation``).

Each is a plain function of the layer signature of
:mod:`uav_subsume_env.guidance.layers`, registered with
:func:`~uav_subsume_env.guidance.register_layer`; read them as templates.
"""

from __future__ import annotations

from uav_subsume_env.guidance.layers import is_registered, register_layer

from . import formation, nofly

__all__ = ["NOFLY_LAYERS", "FORMATION_LAYERS", "register_examples"]

#: the ``nofly`` scenario's layer list (lowest priority first)
NOFLY_LAYERS = ("waypoint", "collision", "uav", "nofly", "ground", "wind")
#: the ``formation`` scenario's layer list
FORMATION_LAYERS = ("waypoint", "formation", "collision", "uav", "ground", "wind")


def register_examples() -> None:
    """Register ``nofly`` and ``formation`` (if not registered already)."""
    if not is_registered("nofly"):
        register_layer(
            "nofly", nofly.no_fly_zone, params=nofly.PARAMS,
            state_size=nofly.STATE_SIZE, limited=False,
        )  # fmt: skip
    if not is_registered("formation"):
        register_layer(
            "formation", formation.formation, params=formation.PARAMS,
            state_size=formation.STATE_SIZE,
        )  # fmt: skip


register_examples()
