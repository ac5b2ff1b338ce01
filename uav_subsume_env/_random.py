"""NumPy's standard normals drawn in compiled code from a ``numpy.random.Generator``.

``Generator.standard_normal`` is NumPy's 256-layer ziggurat
(``random_standard_normal`` in NumPy's ``distributions.c``) over the generator's
bit generator. :func:`standard_normal_k` is the same algorithm, with the tables NumPy
and Numba share, calling the bit generator's own C functions through their addresses
(``BitGenerator.ctypes``): it draws, bit for bit, the values ``standard_normal`` would
have drawn and advances the same generator state, so a stream can be drawn from by
NumPy and by a kernel in turn (``tests/test_random.py`` checks both against NumPy for
every bit generator NumPy ships). Used by :class:`~uav_subsume_env.dynamics.wind.Wind`
to refill its per-aircraft noise inside the compiled driver instead of one NumPy call
per aircraft.

An aircraft's "address row" is ``int64 (3,)``: the bit generator's state pointer, its
``next_uint64`` and its ``next_double``. The :class:`~numpy.random.Generator` it came
from must stay alive while the row is used (the kernels hold only the addresses).

With ``NUMBA_DISABLE_JIT=1`` the same source runs as Python, calling the two C
functions through ``ctypes``.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
from numba.core import config as numba_config
from numba.extending import intrinsic
from numba.np.random._constants import (  # NumPy's ziggurat tables, as Numba ships them
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

from uav_subsume_env._jit import kernel_inline

__all__ = ["bitgen_addresses", "standard_normal_k"]

_U64 = ctypes.CFUNCTYPE(ctypes.c_uint64, ctypes.c_void_p)
_F64 = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)


def bitgen_addresses(gen: np.random.Generator) -> tuple[int, int, int]:
    """(state, next_uint64, next_double) addresses of ``gen``'s bit generator."""
    if not isinstance(gen, np.random.Generator):
        raise ValueError(f"expected a numpy Generator, got {type(gen).__name__}")
    c = gen.bit_generator.ctypes
    return (
        int(c.state_address),
        int(ctypes.cast(c.next_uint64, ctypes.c_void_p).value),
        int(ctypes.cast(c.next_double, ctypes.c_void_p).value),
    )


if numba_config.DISABLE_JIT:

    def _next_uint64(fn, state):  # noqa: ANN001, ANN202
        return np.uint64(_U64(int(fn))(int(state)))

    def _next_double(fn, state):  # noqa: ANN001, ANN202
        return float(_F64(int(fn))(int(state)))

else:
    from llvmlite import ir
    from numba.core import types

    @intrinsic
    def _next_uint64(typingctx, fn, state):  # noqa: ANN001, ANN202
        """``uint64 fn(void *state)``: call the C function at address ``fn``."""

        def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.IntType(64), [vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(f, [builder.inttoptr(args[1], vp)])

        return types.uint64(types.int64, types.int64), codegen

    @intrinsic
    def _next_double(typingctx, fn, state):  # noqa: ANN001, ANN202
        """``double fn(void *state)``: call the C function at address ``fn``."""

        def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.DoubleType(), [vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(f, [builder.inttoptr(args[1], vp)])

        return types.float64(types.int64, types.int64), codegen


@kernel_inline
def standard_normal_k(addr):
    """One N(0, 1) deviate from the bit generator at ``addr`` (int64 (3,), see the
    module docstring), as ``Generator.standard_normal`` draws it."""
    state, f64, fd = addr[0], addr[1], addr[2]
    while True:
        r = _next_uint64(f64, state)
        idx = r & 0xFF
        r >>= 8
        sign = r & 0x1
        rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
        x = rabs * wi_double[idx]
        if sign & 0x1:
            x = -x
        if rabs < ki_double[idx]:
            return x  # 99.3 % of draws
        if idx == 0:  # the tail beyond r
            while True:
                xx = -ziggurat_nor_inv_r * math.log1p(-_next_double(fd, state))
                yy = -math.log1p(-_next_double(fd, state))
                if yy + yy > xx * xx:
                    if (rabs >> 8) & 0x1:
                        return -(ziggurat_nor_r + xx)
                    return ziggurat_nor_r + xx
        elif (fi_double[idx - 1] - fi_double[idx]) * _next_double(
            fd, state
        ) + fi_double[idx] < math.exp(-0.5 * x * x):
            return x
