"""Checkout-only policies and scripts (not installed; ARCHITECTURE.md "agents").

The baseline policy ships inside the package as :mod:`uav_subsume_env.agents`; this
folder re-exports it and holds runnable scripts, e.g. ``python -m agents.baseline``.
"""

from uav_subsume_env.agents import SubsumptionPolicy

__all__ = ["SubsumptionPolicy"]
