"""The package version (one place; ``uav_subsume_env.__version__`` and the results'
provenance read it)."""

__version__ = "0.3.0"
