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
few seconds more compile of that kernel. Never on the rotations or on a large entry
kernel that the driver calls (the compile time would explode again). The world's
point queries of a few lines (``height_above_ground_k``, ``roof_below_k``,
``inside_building_k``, the grid and height-field helpers of ``world/urban.py``) are
inline even where the driver calls them: each out-of-line call passed the 32 arrays
and scalars of ``MapArrays`` (measured ~35 ns a call for ``roof_below_k`` outside the
grid, ~4 ns inlined; same results bit for bit).

LLVM optimisation level 1 (``_Opt1Compiler``, unless ``NUMBA_OPT`` is set): the kernels
are scalar code that LLVM's -O3 extras (vectorisers, more inlining) do not speed up.
Measured in one session, the two levels side by side: cold first step 76 s at -O1 vs
85 s at -O3 (run concurrently, one core each); the paper closed loop 1 x 7 UAVs, best
of 5 one-second runs, 3,197 vs 3,092 aircraft-s/s (within this machine's noise). Only
this project's kernels are affected: the level is set while one of them compiles and
restored after (Numba's machine-code generator keeps the process's level).

With ``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.

The on-disk cache (unless ``NUMBA_CACHE_DIR`` is set) lives in a folder named by a hash
of every source file of the package (:func:`cache_dir`): Numba checks only the
timestamp of a kernel's own file, while the machine code it caches holds that of every
kernel it calls (inlined or linked in), so after an edit of ``guidance/subsumption.py``
the driver in ``envs/core.py`` would load from the cache with the old guidance in it.
Any change of any source starts a fresh cache (one full compile); of the older folders
of the same checkout the newest stays (a process still running it), the rest go.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from numba import njit
from numba.core import config
from numba.core.compiler import Compiler

F = TypeVar("F", bound=Callable)

#: LLVM optimisation level of the project's kernels (NUMBA_OPT, if set, wins)
OPT_LEVEL = 1

_PACKAGE = Path(__file__).resolve().parent


def source_hash() -> str:
    """A hash of every ``.py`` file of the package (names and contents)."""
    h = hashlib.sha1()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(path.relative_to(_PACKAGE).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The Numba cache folder of these sources: ``__pycache__/numba-<hash>`` beside
    the package, or under ``~/.cache/uav_subsume_env`` where the package cannot be
    written; of the other ``numba-*`` folders there the newest stays, the rest go."""
    name = f"numba-{source_hash()}"
    for base in (_PACKAGE / "__pycache__", Path.home() / ".cache" / "uav_subsume_env"):
        try:
            base.mkdir(parents=True, exist_ok=True)
            (base / name).mkdir(exist_ok=True)
        except OSError:
            continue
        if os.access(base / name, os.W_OK):
            (base / name).touch()
            others = sorted(
                (p for p in base.glob("numba-*") if p.name != name),
                key=lambda p: p.stat().st_mtime,
            )
            for old in others[:-1]:  # the newest other one stays (a running process)
                shutil.rmtree(old, ignore_errors=True)
            return base / name
    return _PACKAGE / "__pycache__" / name


if not os.environ.get("NUMBA_CACHE_DIR"):
    config.CACHE_DIR = str(cache_dir())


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


def entry_point(dispatcher: Any, args: tuple) -> Callable:
    """The compiled entry point of ``dispatcher`` for the Numba types of ``args``
    (compiled, or loaded from the cache, once); the dispatcher itself with
    ``NUMBA_DISABLE_JIT=1``. Calling it skips the dispatcher's typing of every
    argument (~0.3 us per array); valid while the arguments keep their types."""
    over = getattr(dispatcher, "overloads", None)
    if over is None:  # NUMBA_DISABLE_JIT=1: plain Python
        return dispatcher
    key = tuple(dispatcher.typeof_pyval(a) for a in args)
    dispatcher.compile(key)  # or load it from the cache; no-op when compiled
    return over[key].entry_point
