"""A registered layer for the training test (always inactive)."""

from uav_subsume_env.guidance import register_layer
from uav_subsume_env.guidance.layers import is_registered


def idle_layer(view, params, state, q_out, w_out):
    """Never active."""
    return 0.0


if not is_registered("idle_layer"):
    register_layer("idle_layer", idle_layer)
