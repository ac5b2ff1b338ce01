"""uav_subsume_env: multi-UAV fixed-wing flight in cities, with subsumption guidance.

``import uav_subsume_env`` loads numpy, gymnasium and pettingzoo only; torch, SB3 and
matplotlib load lazily where they are used.
"""

__version__ = "0.1.0"
