"""A local Ray with 2 CPUs for the whole session (skipped without the ray extra).

Without Ray installed, ``import ray`` would find *this folder* (``tests/`` is on
``sys.path`` under pytest's default import mode) as a namespace package, so
``pytest.importorskip("ray")`` alone would not skip: a module without a file is
treated as missing.
"""

from __future__ import annotations

import sys

import pytest

ray = pytest.importorskip("ray")
if getattr(ray, "__file__", None) is None:  # tests/ray seen as a namespace package
    del sys.modules["ray"]
    pytest.skip(
        "ray is not installed (pip install -e '.[ray]')", allow_module_level=True
    )


@pytest.fixture(scope="session")
def ray_local():
    """``ray`` connected to a local 2-CPU instance; shut down after the session."""
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()
