"""Registered (user) guidance layers: a researcher's task as one more rotation in the
product of eqs. 18-19, compiled with Numba and run inside the compiled driver.

Frames and names as in :mod:`uav_subsume_env.guidance.tasks`: ``q_ab`` rotates b into
a, ``w_ab_c`` is the rate of b relative to a in c, positions NED (frame n) [m].

A layer is a plain Python function of one signature, per aircraft::

    def my_layer(view, params, state, q_out, w_out) -> float:
        ...
        return activity

* ``view``: :class:`LayerView`, what the aircraft senses, and ``q_na`` / ``w_na_a``,
  the composite of the layers below it: the frame ``a`` where this layer stands;
* ``params``: (P,) float64, the layer's parameters in the order given to
  :func:`register_layer` (a scenario may override their values);
* ``state``: (S,) float64, the layer's own memory for this aircraft (zero at reset;
  the function may write it);
* ``q_out`` (4,): the layer's rotation ``q_{a,new}`` (unit, scalar first), written by
  the function; ``w_out`` (3,): its rate ``w_{a,new}^{new}`` [rad/s];
* returns the activity in [0, 1]: 0 is inactive (the identity, exactly, whatever
  ``q_out`` holds), 1 applies ``q_out`` and ``w_out``, and a value between applies
  that fraction of the rotation (``exp(a log q_out)``) and of the rate.

The function must allocate nothing (no ``np.zeros``; write into the outputs and
``state``), like the built-in kernels; it may call any compiled kernel, e.g.
:func:`turn_to_k` or :mod:`uav_subsume_env.rotations`' ``*_k`` functions.
:func:`register_layer` compiles it for the one signature (:data:`LAYER_SIGNATURE`), so
the driver is compiled once for every set of registered layers: it calls them through
Numba first-class function pointers rebuilt from plain addresses
(:class:`UserLayers`, :func:`call_layer_k`), never through Python.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.core import config as numba_config
from numba.core.errors import NumbaExperimentalFeatureWarning, NumbaWarning
from numba.extending import intrinsic
from numpy.typing import NDArray

from uav_subsume_env._jit import _FLAGS, kernel, kernel_inline
from uav_subsume_env.rotations import quat_rotate_inverse_k

from .tasks import RESIDUAL_NAME, TASK_NAMES, roll_free_k

__all__ = [
    "LAYER_SIGNATURE",
    "MAX_USER_LAYERS",
    "LayerView",
    "RegisteredLayer",
    "UserLayers",
    "check_layers",
    "ensure_registered",
    "get_layer",
    "layer_definitions",
    "register_layer",
    "registered_layers",
    "turn_to_k",
    "unregister_layer",
    "user_layers",
]

# the driver's calls through first-class function types are one of Numba's
# "experimental" features; the warning says nothing a user can act on
warnings.filterwarnings(
    "ignore", ".*First-class function type", NumbaExperimentalFeatureWarning
)

#: At most this many registered layers in one layer list.
MAX_USER_LAYERS = 4

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


class LayerView(NamedTuple):
    """What a registered layer sees of one aircraft at one guidance step.

    Attributes:
        t: time since the aircraft's (re)start [s] (the guidance steps it has taken
            times dt).
        dt: guidance step [s].
        uav: index of this aircraft among ``p_u_n``'s rows (its env's UAVs).
        p_n, v_n: (3,) position [m] and ground velocity [m/s].
        Va: airspeed [m/s].
        wind_n: (3,) wind [m/s].
        q_na: (4,) the composite of the layers below (frame a, where this layer
            stands; identity for the lowest layer).
        w_na_a: (3,) its rate, in a [rad/s].
        p_wp_n: (3,) the current waypoint [m].
        wp_index: its index.
        p_g_n: (3,) nearest ground point (or roof below) [m].
        p_o_n, p_o_dot_n: (K, 3) the sensor slots' closest points and their sliding
            velocities (buildings, then UAVs) [m], [m/s].
        valid: (K,) bool, slot holds an obstacle.
        is_uav: (K,) bool, slot is a UAV.
        p_u_n, v_u_n: (U, 3) positions and ground velocities of the env's UAVs
            (row ``uav`` is this one; a crashed or arrived UAV stays where it
            stopped, with its last velocity) [m], [m/s].
        arrived_u: (U,) bool, the env's UAVs that reached their final waypoint.
    """

    t: float
    dt: float
    uav: int
    p_n: NDArray[np.float64]
    v_n: NDArray[np.float64]
    Va: float
    wind_n: NDArray[np.float64]
    q_na: NDArray[np.float64]
    w_na_a: NDArray[np.float64]
    p_wp_n: NDArray[np.float64]
    wp_index: int
    p_g_n: NDArray[np.float64]
    p_o_n: NDArray[np.float64]
    p_o_dot_n: NDArray[np.float64]
    valid: NDArray[np.bool_]
    is_uav: NDArray[np.bool_]
    p_u_n: NDArray[np.float64]
    v_u_n: NDArray[np.float64]
    arrived_u: NDArray[np.bool_]


_V1, _V2, _B1 = types.float64[::1], types.float64[:, ::1], types.boolean[::1]
_F, _I = types.float64, types.int64
#: Numba type of :class:`LayerView` as the compiled composer builds it.
LAYER_VIEW_TYPE = types.NamedTuple(
    [_F, _F, _I, _V1, _V1, _F, _V1, _V1, _V1, _V1, _I, _V1]
    + [_V2, _V2, _B1, _B1, _V2, _V2, _B1],
    LayerView,
)
#: ``activity = fn(view, params, state, q_out, w_out)``, every array C-contiguous.
LAYER_SIGNATURE = types.float64(LAYER_VIEW_TYPE, _V1, _V1, _V1, _V1)
_FN_TYPE = types.FunctionType(LAYER_SIGNATURE)
_COMPILE_FLAGS = {k: v for k, v in _FLAGS.items() if k != "cache"}


class UserLayers(NamedTuple):
    """The registered layers of one layer list, as the compiled composer takes them.

    Attributes:
        addr: (MAX_USER_LAYERS, 2) int64, slot j's compiled function as Numba's
            first-class function addresses (C wrapper, native entry; slot j = the
            j-th registered layer of the list, unused slots the inactive layer).
            Plain integers, so that passing them costs nothing per driver call (a
            tuple of function objects is converted back, in Python, at every call:
            see :func:`call_layer_k`).
        params: (MAX_USER_LAYERS, P) float64, slot j's parameters in its first
            entries.
        limited: (MAX_USER_LAYERS,) bool, slot j is switched off while a safety
            layer above it detects a threat, and ``registered_hold`` after
            (:func:`register_layer`'s ``limited``).
    """

    addr: NDArray[np.int64]
    params: NDArray[np.float64]
    limited: NDArray[np.bool_]


# Every compiled layer function ever handed out stays alive here: the kernels hold
# only their addresses (replace=True or unregister must not free code in use).
_KEEP: list = []
# NUMBA_DISABLE_JIT: "addresses" are ids, resolved back to the Python functions
_BY_ID: dict[int, Callable] = {}


def _addresses(compiled: Any) -> tuple[int, int]:
    """(C wrapper, native entry) addresses of a function compiled for
    :data:`LAYER_SIGNATURE` (:func:`call_layer_k` rebuilds the function from
    them)."""
    _KEEP.append(compiled)
    if not hasattr(compiled, "get_compile_result"):  # NUMBA_DISABLE_JIT
        _BY_ID[id(compiled)] = compiled
        return id(compiled), id(compiled)
    from numba.experimental.function_type import (
        _get_jit_address,
        _get_wrapper_address,
    )

    return (
        int(_get_wrapper_address(compiled, LAYER_SIGNATURE)),
        int(_get_jit_address(compiled, LAYER_SIGNATURE)),
    )


@intrinsic
def _function_at(typingctx, c_addr, jit_addr):  # noqa: ANN001, ANN202
    """The first-class function value (:data:`LAYER_SIGNATURE`) at these
    addresses, as Numba's unboxing of a function object builds it (its data
    model: c_addr, py_addr, jit_addr; a call goes through jit_addr)."""

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        sfunc = cgutils.create_struct_proxy(_FN_TYPE)(context, builder)
        vp = context.get_value_type(types.voidptr)
        sfunc.c_addr = builder.inttoptr(args[0], vp)
        sfunc.jit_addr = builder.inttoptr(args[1], vp)
        return sfunc._getvalue()

    return _FN_TYPE(types.int64, types.int64), codegen


if numba_config.DISABLE_JIT:

    def call_layer_k(ul, j, view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
        """Call registered layer slot j (plain Python: the function itself)."""
        return _BY_ID[int(ul.addr[j, 1])](view, params, state, q_out, w_out)

else:

    @kernel_inline
    def call_layer_k(ul, j, view, params, state, q_out, w_out):  # noqa: ANN001, ANN201
        """Call registered layer slot j through its function pointer."""
        fn = _function_at(ul.addr[j, 0], ul.addr[j, 1])
        return fn(view, params, state, q_out, w_out)


@dataclass(frozen=True)
class RegisteredLayer:
    """A registered layer: its name, function, parameters and state size."""

    name: str
    fn: Callable[..., float]
    compiled: Any
    param_names: tuple[str, ...]
    defaults: tuple[float, ...]
    state_size: int
    address: tuple[int, int] = (0, 0)
    limited: bool = True

    def params(self, overrides: Mapping[str, float] | None = None) -> NDArray:
        """(P,) float64 parameters: the defaults with ``overrides`` by name."""
        vals = dict(zip(self.param_names, self.defaults))
        for k, v in (overrides or {}).items():
            if k not in vals:
                raise ValueError(
                    f"guidance layer {self.name!r} has no parameter {k!r}; "
                    f"its parameters: {list(self.param_names)}"
                )
            vals[k] = _finite(v, f"parameter {k!r} of layer {self.name!r}")
        return np.array([vals[k] for k in self.param_names], np.float64)


_REGISTRY: dict[str, RegisteredLayer] = {}


def _finite(v: Any, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return f


def _compile(fn: Callable, name: str, cache: bool = True, **extra: Any) -> Any:
    """``fn`` compiled for :data:`LAYER_SIGNATURE` with the kernels' flags, cached
    on disk where Numba can (a function in a file; not one typed at a prompt) and
    ``cache`` (Numba's cache index does not tell ``extra`` flags apart)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaExperimentalFeatureWarning)
        warnings.simplefilter("ignore", NumbaWarning)  # "cannot cache": compiled anyway
        try:
            try:
                flags = {**_COMPILE_FLAGS, **extra, "cache": bool(cache)}
                return njit(LAYER_SIGNATURE, **flags)(fn)
            except RuntimeError as e:  # no cache locator (no source file)
                if "cache" not in str(e):
                    raise
                return njit(LAYER_SIGNATURE, **_COMPILE_FLAGS, **extra)(fn)
        except Exception as e:  # Numba's typing/lowering errors: one line
            raise ValueError(
                f"guidance layer {name!r} does not compile with the layer signature "
                f"fn(view, params, state, q_out, w_out) -> float: {_first_line(e)}"
            ) from None


def _first_line(e: Exception) -> str:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(e))
    lines = [s.strip() for s in text.splitlines() if s.strip()]
    skip = ("Failed in nopython mode pipeline", "During:", "File ")
    useful = [s for s in lines if not s.startswith(skip)]
    out = " ".join(useful[:3]) if useful else type(e).__name__
    return out[:400]


def probe_view(U: int = 2, K: int = 3) -> LayerView:
    """A plausible :class:`LayerView` (level flight north at 100 m, a waypoint 1 km
    ahead, nothing in the sensors, a second UAV 200 m east): the one
    :func:`register_layer` checks a layer on, and a start for unit tests."""
    p_u = np.zeros((U, 3))
    p_u[:, 2] = -100.0
    p_u[:, 1] = 200.0 * np.arange(U)
    v_u = np.zeros((U, 3))
    v_u[:, 0] = 25.0
    return LayerView(
        t=0.0, dt=0.01, uav=0, p_n=p_u[0].copy(), v_n=v_u[0].copy(), Va=25.0,
        wind_n=np.zeros(3), q_na=np.array([1.0, 0.0, 0.0, 0.0]), w_na_a=np.zeros(3),
        p_wp_n=np.array([1000.0, 0.0, -100.0]), wp_index=0,
        p_g_n=np.array([0.0, 0.0, 0.0]), p_o_n=np.zeros((K, 3)),
        p_o_dot_n=np.zeros((K, 3)), valid=np.zeros(K, bool),
        is_uav=np.zeros(K, bool), p_u_n=p_u, v_u_n=v_u, arrived_u=np.zeros(U, bool),
    )  # fmt: skip


def _probe(layer: RegisteredLayer) -> None:
    """Run the layer once on :func:`probe_view` with bounds checks on: a clear error
    for an index out of range, a non-finite or out-of-range activity, a non-unit
    quaternion or a non-finite rate."""
    name = layer.name
    checked = _compile(layer.fn, name, cache=False, boundscheck=True)
    q, w = np.full(4, np.nan), np.full(3, np.nan)
    state = np.zeros(layer.state_size)
    try:
        a = checked(probe_view(), layer.params(), state, q, w)
    except IndexError:
        raise ValueError(
            f"guidance layer {name!r} indexes out of range: q_out is (4,), w_out (3,), "
            f"state ({layer.state_size},), params ({len(layer.param_names)},)"
        ) from None
    except Exception as e:
        raise ValueError(f"guidance layer {name!r} failed on a probe: {e}") from None
    if not (math.isfinite(a) and 0.0 <= a <= 1.0):
        raise ValueError(
            f"guidance layer {name!r} returned activity {a!r}; it must return a "
            "number in [0, 1]"
        )
    if a > 0.0:
        nq = float(np.sqrt(np.sum(q * q)))
        if not (np.all(np.isfinite(q)) and abs(nq - 1.0) < 1e-6):
            raise ValueError(
                f"guidance layer {name!r} is active but q_out = {q.tolist()} is not a "
                "unit quaternion (write all 4 entries, scalar first)"
            )
        if not np.all(np.isfinite(w)):
            raise ValueError(
                f"guidance layer {name!r} is active but w_out = {w.tolist()} is not "
                "finite (write all 3 entries, rad/s)"
            )


def register_layer(
    name: str,
    fn: Callable[..., float],
    *,
    params: Mapping[str, float] | None = None,
    state_size: int = 0,
    limited: bool = True,
    replace: bool = False,
) -> RegisteredLayer:
    """Register ``fn`` as the guidance layer ``name`` (see the module docstring).

    Args:
        name: the layer's name in ``layers=(...)``; not a built-in or residual name.
        fn: ``fn(view, params, state, q_out, w_out) -> activity``, plain Python with
            numpy scalars, compiled here with Numba.
        params: parameter names and default values (their order is the order of
            ``params`` in ``fn``); a scenario overrides values with
            ``guidance_overrides={"layer_params": {name: {...}}}``.
        state_size: floats of per-aircraft memory (``state``), zero at reset.
        limited: switch the layer off (the identity) from the moment a safety
            layer (collision, uav, ground) ranked above it detects a threat, before
            that layer activates (the residuals' detection test, issue 13), until
            ``GuidanceConfig.registered_hold`` (2 s) after the last detection:
            without it, a layer below the safety layers that turned at the nearest
            UAV caused 4 collisions in 350 paper flights where the baseline has
            none. False for a layer that is a safety constraint itself (the
            ``nofly`` example).
        replace: allow replacing a layer registered under the same name.

    Returns:
        The :class:`RegisteredLayer`.

    Raises:
        ValueError: a bad name, a function that does not compile, indexes out of
            range, or returns a bad activity or quaternion on a probe view.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(
            f"layer name must be an identifier (letters, digits, _), got {name!r}"
        )
    if name in TASK_NAMES or RESIDUAL_NAME.fullmatch(name):
        raise ValueError(f"{name!r} is a built-in layer name; choose another")
    if name in _REGISTRY and not replace:
        raise ValueError(
            f"guidance layer {name!r} is already registered (replace=True to replace)"
        )
    if not callable(fn):
        raise ValueError(f"layer {name!r}: fn must be a function, got {fn!r}")
    fn = getattr(fn, "py_func", fn)  # an @njit function: its Python source
    if not (isinstance(state_size, int | np.integer) and 0 <= state_size <= 64):
        raise ValueError(
            f"state_size must be an integer in [0, 64], got {state_size!r}"
        )
    p = dict(params or {})
    for k in p:
        if not isinstance(k, str) or not _NAME.fullmatch(k):
            raise ValueError(f"layer {name!r}: bad parameter name {k!r}")
    defaults = tuple(
        _finite(v, f"parameter {k!r} of layer {name!r}") for k, v in p.items()
    )
    layer = RegisteredLayer(
        name=name,
        fn=fn,
        compiled=_compile(fn, name),
        param_names=tuple(p),
        defaults=defaults,
        state_size=int(state_size),
        limited=bool(limited),
    )
    _probe(layer)
    layer = dataclasses.replace(layer, address=_addresses(layer.compiled))
    _REGISTRY[name] = layer
    return layer


def layer_definitions(names: Sequence[str]) -> tuple[dict[str, Any], ...]:
    """Plain-data definitions of the registered layers ``names`` (module and name
    of the function, parameter defaults, state size), for another process to
    register them the same way (:func:`ensure_registered`): evaluation workers and
    Ray tasks start without the layers this process registered."""
    out = []
    for name in names:
        layer = get_layer(name)
        out.append(
            {
                "name": name,
                "module": layer.fn.__module__,
                "function": layer.fn.__qualname__,
                "params": dict(zip(layer.param_names, layer.defaults)),
                "state_size": layer.state_size,
                "limited": layer.limited,
            }
        )
    return tuple(out)


def ensure_registered(definitions: Sequence[Mapping[str, Any]]) -> None:
    """Register each of :func:`layer_definitions`' entries that is not registered
    here (importing its module; a function of a script's ``__main__`` is found when
    the script registers it at import, as a spawned worker re-runs it).

    Raises:
        ValueError: the module or function cannot be found (named).
    """
    import importlib

    for d in definitions:
        if is_registered(d["name"]):
            continue
        try:
            obj: Any = importlib.import_module(d["module"])
            for part in d["function"].split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as e:
            raise ValueError(
                f"guidance layer {d['name']!r}: cannot find its function "
                f"{d['module']}.{d['function']} in this process ({e})"
            ) from None
        if is_registered(d["name"]):  # importing the module registered it
            continue
        register_layer(
            d["name"], obj, params=d["params"], state_size=int(d["state_size"]),
            limited=bool(d.get("limited", True)),
        )  # fmt: skip


def unregister_layer(name: str) -> None:
    """Remove a registered layer (no error if absent)."""
    _REGISTRY.pop(name, None)


def registered_layers() -> tuple[str, ...]:
    """Names of the registered layers."""
    return tuple(_REGISTRY)


def is_registered(name: str) -> bool:
    """``name`` is a registered layer."""
    return name in _REGISTRY


def get_layer(name: str) -> RegisteredLayer:
    """The registered layer ``name``.

    Raises:
        ValueError: not registered (the message names it and the registered ones).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        have = ", ".join(_REGISTRY) or "none"
        raise ValueError(
            f"guidance layer {name!r} is not registered (registered: {have}); "
            "register it with uav_subsume_env.guidance.register_layer before use"
        ) from None


def _inactive(view, params, state, q_out, w_out):  # noqa: ANN001, ANN202
    """An empty slot: always inactive."""
    return 0.0


_INACTIVE: list = []


def _inactive_address() -> tuple[int, int]:
    if not _INACTIVE:
        _INACTIVE.append(_addresses(_compile(_inactive, "_inactive")))
    return _INACTIVE[0]


def check_layers(
    names: Sequence[str],
    layer_params: Mapping[str, Mapping[str, float]] | None = None,
) -> tuple[list[RegisteredLayer], dict[str, Mapping[str, float]]]:
    """The registered layers ``names`` and the checked ``layer_params`` (what a
    scenario validates; nothing is compiled).

    Raises:
        ValueError: more than :data:`MAX_USER_LAYERS`, an unregistered name, or
            ``layer_params`` naming an unregistered layer or an unknown parameter
            (values for a registered layer not in ``names`` are unused).
    """
    names = tuple(names)
    if len(names) > MAX_USER_LAYERS:
        raise ValueError(
            f"at most {MAX_USER_LAYERS} registered layers in one layer list, got "
            f"{len(names)}: {list(names)}"
        )
    layer_params = dict(layer_params or {})
    for other, values in layer_params.items():  # a registered layer, known names
        get_layer(other).params(values)
    return [get_layer(x) for x in names], layer_params


def user_layers(
    names: Sequence[str],
    layer_params: Mapping[str, Mapping[str, float]] | None = None,
) -> UserLayers:
    """The :class:`UserLayers` of the registered layers ``names`` (in slot order).

    Raises:
        ValueError: as :func:`check_layers`.
    """
    layers, layer_params = check_layers(names, layer_params)
    P = max([len(x.param_names) for x in layers] + [1])
    params = np.zeros((MAX_USER_LAYERS, P))
    addr = np.tile(np.array(_inactive_address(), np.int64), (MAX_USER_LAYERS, 1))
    limited = np.zeros(MAX_USER_LAYERS, np.bool_)
    for j, layer in enumerate(layers):
        addr[j] = layer.address
        limited[j] = layer.limited
        v = layer.params(layer_params.get(layer.name))
        params[j, : v.size] = v
    return UserLayers(addr, params, limited)


# ------------------------------------------------------------------------ helpers


@kernel
def turn_to_k(q_na, d_n, q_out):
    """The rotation q_{a,new} of the frame a (``q_na``) that turns its x axis onto the
    direction ``d_n`` (3,), roll-free as the waypoint task's frame
    (:func:`~uav_subsume_env.guidance.tasks.roll_free_k` of d^a = R_n^a d_n); the
    identity for a zero d_n. The layer's fn writes it into ``q_out`` (4,)."""
    d_a = q_out[1:4]  # scratch: roll_free_k reads it before it writes q_out
    quat_rotate_inverse_k(q_na, d_n, d_a)
    if d_a[0] * d_a[0] + d_a[1] * d_a[1] + d_a[2] * d_a[2] < 1e-24:
        q_out[0], q_out[1], q_out[2], q_out[3] = 1.0, 0.0, 0.0, 0.0
        return
    roll_free_k(d_a, q_out)
