"""The one Numba decorator of the compiled core (issue 11).

Every per-aircraft kernel and every compiled loop of the project is ``@kernel``:

* ``cache=True``: compiled once per machine, cached beside the sources;
* ``error_model="numpy"``: a division by zero gives inf / NaN as numpy does, with no
  exception branch (every division in the kernels is guarded anyway);
* ``_nrt=False``: no reference counting. The kernels allocate nothing (outputs are
  passed in), so they need no runtime; with it on, each call that passes a NamedTuple
  of arrays costs ~50 atomic increments and decrements (measured 0.3-1 us per call);
  an allocation in a kernel becomes a compile error instead of a silent cost;
* ``nogil=True``: the env driver runs envs in Python threads (:mod:`.envs.core`);
* not inlined at the Numba IR level (``inline="never"``): inlining every kernel into
  the driver made it one function that took ~150 s to compile; separately compiled
  kernels compile in seconds each and are cached per module.

``@kernel_inline`` (the same flags, ``inline="always"``) is only for the small
internal kernels of a module that one of its entry kernels calls (a task into the
guidance step, a force term into the RK4 step): an out-of-line call copies every
array of its NamedTuple arguments (~9 machine words each), which costs more than
the work of a small kernel; inlined into its entry kernel it costs nothing, for a
few seconds more compile of that kernel. Never on the rotations or on an entry
kernel that the driver calls (the compile time would explode again).

With ``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from numba import njit

F = TypeVar("F", bound=Callable)


def kernel(fn: F) -> F:
    """Compile ``fn`` with the project's flags (see the module docstring)."""
    return njit(cache=True, error_model="numpy", _nrt=False, nogil=True)(fn)


def kernel_inline(fn: F) -> F:
    """:func:`kernel`, inlined into its callers at the Numba IR level (see above)."""
    return njit(
        cache=True, error_model="numpy", _nrt=False, nogil=True, inline="always"
    )(fn)
