"""Cost of a registered (user) guidance layer in the compiled driver (issue 16).

The paper closed loop of ``bench_core.py`` (1 env x 7 UAVs, one core, turbulence on,
aircraft-seconds of live flight per wall-second from 20 s to 60 s of flight) with the
default layers, and with one more trivial registered layer above ``ground``:
``idle`` (always inactive: the view is built and the function called, every
substep) and ``identity`` (always active with the identity rotation: the composer
also multiplies it in). Rounds alternate the three, best round of each reported,
and the ratio to the default layers. First, what passing 4 layers costs per driver
call as Numba function objects and as the addresses the driver takes.

    python benchmarks/bench_user_layer.py [--seconds 3] [--rounds 5] [--envs 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_core import bench

from uav_subsume_env.guidance import DEFAULT_LAYERS, register_layer


def idle(view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
    """Always inactive."""
    return 0.0


def identity(view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
    """Always active, the identity rotation and zero rate."""
    q_out[0], q_out[1], q_out[2], q_out[3] = 1.0, 0.0, 0.0, 0.0
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0


def unbox_cost(calls: int = 20000) -> dict[str, float]:
    """Microseconds per call of a compiled function that takes the registered layers
    as the driver could: a tuple of 4 compiled layer functions (Numba converts each
    to a first-class function value in Python at every call) or the (4, 2) array of
    their addresses that :class:`~uav_subsume_env.guidance.layers.UserLayers`
    holds."""
    from numba import njit

    from uav_subsume_env._jit import entry_point
    from uav_subsume_env.guidance.layers import _compile, _inactive_address

    @njit(nogil=True)
    def take(fns, addr):  # noqa: ANN001, ANN202
        return addr[0, 0]

    fn = _compile(idle, "idle_unboxed")
    addr = np.tile(np.array(_inactive_address(), np.int64), (4, 1))
    out = {}
    for name, args in (("function objects", ((fn,) * 4, addr)),
                       ("addresses", (None, addr))):  # fmt: skip
        call = entry_point(take, args)
        for _ in range(100):
            call(*args)
        t0 = time.perf_counter()
        for _ in range(calls):
            call(*args)
        out[name] = (time.perf_counter() - t0) / calls * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--envs", type=int, default=1)
    a = ap.parse_args()
    register_layer("idle", idle)
    register_layer("identity", identity)
    top = DEFAULT_LAYERS.index("ground") + 1
    cases = {
        "default layers": None,
        "+ idle user layer": DEFAULT_LAYERS[:top] + ("idle",) + DEFAULT_LAYERS[top:],
        "+ identity user layer": (
            DEFAULT_LAYERS[:top] + ("identity",) + DEFAULT_LAYERS[top:]
        ),
    }
    for layers in cases.values():  # compile (or load) each before timing
        bench(a.envs, 0.05, layers=layers)
    best = {k: 0.0 for k in cases}
    for _ in range(a.rounds):
        for name, layers in cases.items():
            best[name] = max(best[name], bench(a.envs, a.seconds, layers=layers))
    base = best["default layers"]
    for name, us in unbox_cost().items():
        print(f"4 layers passed as {name}: {us:8.2f} us per driver call")
    print(f"paper closed loop, {a.envs} env x 7 UAVs, best of {a.rounds} rounds")
    for name, v in best.items():
        print(f"{name:<22} {v:>9,.0f} aircraft-s/s   {v / base:5.3f}x")


if __name__ == "__main__":
    main()
