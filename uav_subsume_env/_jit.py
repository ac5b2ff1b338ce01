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

LLVM optimisation level 1 (``_Opt1Compiler``, unless ``NUMBA_OPT`` is set): the kernels
are scalar code that LLVM's -O3 extras (vectorisers, more inlining) do not speed up.
Measured in one session, the two levels side by side: cold first step 76 s at -O1 vs
85 s at -O3 (run concurrently, one core each); the paper closed loop 1 x 7 UAVs, best
of 5 one-second runs, 3,197 vs 3,092 aircraft-s/s (within this machine's noise). Only
this project's kernels are affected: the level is set while one of them compiles and
restored after (Numba's machine-code generator keeps the process's level).

With ``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit
from numba.core import config
from numba.core.compiler import Compiler

F = TypeVar("F", bound=Callable)

#: LLVM optimisation level of the project's kernels (NUMBA_OPT, if set, wins)
OPT_LEVEL = 1


class _Opt1Compiler(Compiler):
    """Numba's default pipeline, run at LLVM -O:data:`OPT_LEVEL` (see the module
    docstring); Numba reads ``config.OPT`` when it builds each pass manager, all
    inside this call (the global compiler lock holds other compilations off)."""

    def _compile_core(self) -> Any:
        if "NUMBA_OPT" in os.environ:
            return super()._compile_core()
        old = config.OPT
        config.OPT = type(old)(OPT_LEVEL)
        try:
            return super()._compile_core()
        finally:
            config.OPT = old


_FLAGS = dict(
    cache=True,
    error_model="numpy",
    _nrt=False,
    nogil=True,
    pipeline_class=_Opt1Compiler,
)


def kernel(fn: F) -> F:
    """Compile ``fn`` with the project's flags (see the module docstring)."""
    return njit(**_FLAGS)(fn)


def kernel_inline(fn: F) -> F:
    """:func:`kernel`, inlined into its callers at the Numba IR level (see above)."""
    return njit(**_FLAGS, inline="always")(fn)
