"""Policies over the public env API: the paper's subsumption baseline.

Shipped inside the ``uav_subsume_env`` namespace (``uav_subsume_env.agents``) so that no
top-level ``agents`` module is installed; the checkout's ``agents/`` folder re-exports
it and holds runnable scripts (``python -m agents.baseline``).
"""

from .subsumption import SubsumptionPolicy

__all__ = ["SubsumptionPolicy"]
