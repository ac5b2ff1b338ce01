"""Properties every compiled kernel of the package shares."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import numba
import pytest
from numba.core.registry import CPUDispatcher

import uav_subsume_env

_FRONT_ENDS = ("rllib", "torchrl", "benchmarl", "ray")


def _kernels() -> list[tuple[str, CPUDispatcher]]:
    out = []
    for info in pkgutil.walk_packages(uav_subsume_env.__path__, "uav_subsume_env."):
        if any(w in info.name for w in _FRONT_ENDS):
            continue  # adapters to other libraries: no kernels, heavy imports
        try:
            mod = importlib.import_module(info.name)
        except ImportError:  # optional extras (ray, torchrl, ...) not installed
            continue
        for name, obj in vars(mod).items():
            own = getattr(getattr(obj, "py_func", None), "__module__", None)
            if isinstance(obj, CPUDispatcher) and own == mod.__name__:
                out.append((f"{mod.__name__}.{name}", obj))
    return out


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="kernels are plain functions")
def test_no_kernel_has_default_arguments():
    """A call from Python that leaves arguments to their defaults takes Numba's slow
    dispatch path (~55 us for a one-line kernel, ~3 ms for one with the driver's
    arguments, against ~0.6 us given; docs/INTERNALS.md), so no kernel declares
    any."""
    kernels = _kernels()
    assert len(kernels) > 100  # the scan finds the package's kernels
    with_defaults = [
        name
        for name, k in kernels
        if any(
            p.default is not p.empty
            for p in inspect.signature(k.py_func).parameters.values()
        )
    ]
    assert with_defaults == []
