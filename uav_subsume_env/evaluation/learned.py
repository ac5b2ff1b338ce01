"""Residual policies for evaluation: saved SB3 models, random and adversarial ones.

Each policy works on a batch of observations (``act_array(obs (n, D)) -> (n, A)``),
so the same object drives the PettingZoo env through the harness (``act(dict)``, one
forward pass for all live agents) and the training vector env
(:class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv`), e.g. in ``train/safety.py``.

Specs for :func:`~uav_subsume_env.evaluation.load_policy` (the loaders of
:data:`LOADERS`, which :mod:`.policies` registers; this module does not import the
registry):

- ``"sb3:PATH"`` (or ``"sb3:ALGO:PATH"``): a stable-baselines3 model saved by
  ``python -m train`` (``model.zip``; the algorithm is read from the ``model.json``
  beside it, else given as ``ALGO`` = ``ppo``/``sac``/``td3``/``a2c``/``ddpg``, else
  tried in turn), deterministic actions, CPU;
- ``"random_residual"`` (or ``"random_residual:SCALE"``): uniform residual actions in
  ``[-SCALE, SCALE]`` (default 1), seeded by the episode seed;
- ``"adversarial:ground"`` / ``"adversarial:obstacle"``: the maximum residual
  rotation that turns the nose toward the ground, or toward the nearest obstacle
  candidate in the observation (zero while there is none, so that it flies the
  baseline until it sees something to hit).

Adversarial geometry: with the body axes from the observation's ``attitude`` slice
(``R_b^n`` columns x, y; z = x cross y) and the target direction ``d_n`` (NED), the
direction in body axes is ``d_b = R_n^b d_n`` and the rotation axis that turns body x
toward it is ``x_b cross d_b``; the action is that unit vector (norm 1, i.e. the full
``residual_max_angle``). The residual is expressed in the frame left by the layers
below its slot, close to the body frame while the aircraft tracks its reference;
that approximation is what makes it adversarial *from observations alone*.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "warn_other_layers",
    "ArrayPolicy",
    "SB3Policy",
    "RandomResidualPolicy",
    "AdversarialResidualPolicy",
    "LOADERS",
    "load_sb3_model",
]

_ALGOS = ("ppo", "sac", "td3", "a2c", "ddpg")


def _env_info(env: Any) -> tuple[Any, tuple[str, ...], Any]:
    """(layout, agents, action space) of a PettingZoo env or a training vector env."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    layout = getattr(base, "layout", None)
    if hasattr(base, "possible_agents"):
        agents = tuple(base.possible_agents)
        space = base.action_space(agents[0])
    else:  # UavSubsumeVecEnv
        agents = tuple(f"slot_{k}" for k in range(base.num_envs))
        space = base.action_space
    return layout, agents, space


class ArrayPolicy:
    """Base: batched ``act_array``; ``act`` maps ``{agent: obs}`` to actions."""

    name = "array"
    #: True when ``act`` depends on the observations only (no per-episode state), so
    #: that one instance may act for many episodes flown side by side.
    stateless = True

    def __init__(self, env: Any) -> None:
        self.layout, self.agents, self.action_space = _env_info(env)
        self.action_dim = int(np.prod(self.action_space.shape))
        self._dtype = self.action_space.dtype

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode (stateless by default)."""

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A) actions for (n, D) observations."""
        raise NotImplementedError

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        """Actions of the live agents (one batched call)."""
        if not observations:
            return {}
        names = list(observations)
        obs = np.stack([np.asarray(observations[a]) for a in names])
        acts = np.asarray(self.act_array(obs), dtype=self._dtype)
        return {a: acts[i] for i, a in enumerate(names)}


# --------------------------------------------------------------------- SB3 models


def _sidecar(path: Path) -> dict[str, Any]:
    for cand in (path.with_suffix(".json"), path.parent / "model.json"):
        if cand.is_file():
            try:
                return json.loads(cand.read_text())
            except (OSError, ValueError):
                return {}
    return {}


def load_sb3_model(path: str | Path, algo: str | None = None, device: str = "cpu"):
    """Load a saved SB3 model (algorithm from ``algo``, the sidecar, or tried).

    Returns:
        ``(model, meta)`` with ``meta`` the sidecar dict (may be empty).
    """
    import stable_baselines3 as sb3

    p = Path(path)
    if not p.exists() and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.is_file():
        raise ValueError(f"sb3 policy: no model file at {str(path)!r}")
    meta = _sidecar(p)
    algo = (algo or meta.get("algo") or "").lower() or None
    if algo is not None and algo not in _ALGOS:
        raise ValueError(f"sb3 policy: unknown algorithm {algo!r}; known: {_ALGOS}")
    tries = [algo] if algo else list(_ALGOS)
    errors = []
    for a in tries:
        cls = getattr(sb3, a.upper())
        try:
            return cls.load(str(p), device=device), meta
        except Exception as e:  # wrong algorithm for this zip: try the next
            errors.append(f"{a}: {type(e).__name__}: {e}")
    raise ValueError(f"sb3 policy: could not load {str(p)!r}: " + "; ".join(errors))


def warn_other_layers(kind: str, path: Any, trained: Any, env: Any) -> None:
    """Warn (once per load) when a learned policy of ``kind`` ("sb3", "rllib",
    "benchmarl") at ``path`` was trained with other guidance layers than ``env``
    flies: a residual slot's meaning depends on the layers around it."""
    layers = getattr(env, "layers", None)
    if trained is None or layers is None or tuple(trained) == tuple(layers):
        return
    import warnings

    warnings.warn(
        f"{kind} policy {path} was trained with layers {tuple(trained)}, the env has "
        f"{tuple(layers)} (pass the same layers to evaluate it as trained)",
        stacklevel=3,
    )


def trained_layers(policy: str) -> tuple[str, ...] | None:
    """The guidance layers a policy spec was trained with, from its sidecar
    (``sb3:PATH`` only), or None: what :func:`~uav_subsume_env.evaluation.evaluate`
    flies it with unless ``layers`` is overridden (the observation holds one activity
    per layer, so a model only fits the layer list it was trained on)."""
    name, _, arg = str(policy).partition(":")
    if name != "sb3" or not arg:
        return None
    algo, sep, rest = arg.partition(":")
    p = Path(rest if sep and algo.lower() in _ALGOS else arg)
    if not p.exists() and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    layers = _sidecar(p).get("layers") if p.is_file() else None
    return tuple(layers) if layers else None


class SB3Policy(ArrayPolicy):
    """A saved SB3 model as a residual policy (shared by all agents).

    Args:
        env: the env it acts in (spaces are checked against the model's).
        path: ``model.zip``.
        algo: algorithm name, when not in the sidecar.
        deterministic: greedy actions (default).
        device: torch device for inference (default CPU).
    """

    name = "sb3"

    def __init__(
        self,
        env: Any,
        path: str | Path,
        algo: str | None = None,
        deterministic: bool = True,
        device: str = "cpu",
    ) -> None:
        super().__init__(env)
        self.model, self.meta = load_sb3_model(path, algo, device)
        self.path = str(path)
        self.deterministic = bool(deterministic)
        mo, ma = self.model.observation_space, self.model.action_space
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        eo = (
            base.observation_space(self.agents[0])
            if hasattr(base, "possible_agents")
            else base.observation_space
        )
        if tuple(mo.shape) != tuple(eo.shape):
            raise ValueError(
                f"sb3 policy {self.path}: model observations have shape {mo.shape}, "
                f"the env's {eo.shape} (different scenario, layers or options?)"
            )
        if tuple(ma.shape) != tuple(self.action_space.shape):
            raise ValueError(
                f"sb3 policy {self.path}: model actions have shape {ma.shape}, the "
                f"env's {self.action_space.shape}"
            )
        self._obs_dtype = mo.dtype
        warn_other_layers("sb3", self.path, self.meta.get("layers"), base)

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A) model actions (clipped to the Box by SB3's ``predict``).

        The forward pass runs on one torch thread: a second one spins beside the
        simulator's threads and made the shipped ``trap_escape_ppo.zip`` evaluate 7x
        slower here (15.3 s against 2.2 s); the actions are the same.
        """
        import torch

        threads = torch.get_num_threads()
        try:
            if threads != 1:
                torch.set_num_threads(1)
            a, _ = self.model.predict(
                np.asarray(obs, dtype=self._obs_dtype),
                deterministic=self.deterministic,
            )
        finally:
            if threads != 1:
                torch.set_num_threads(threads)
        return np.asarray(a).reshape(len(obs), -1)


# --------------------------------------------------------------------- scripted


class RandomResidualPolicy(ArrayPolicy):
    """Uniform residual actions in ``[-scale, scale]`` (seeded per episode)."""

    name = "random_residual"
    stateless = False  # its stream is seeded per episode

    def __init__(self, env: Any, scale: float = 1.0, seed: int | None = 0) -> None:
        super().__init__(env)
        if not 0.0 < float(scale) <= 1.0:
            raise ValueError(f"random_residual: scale must be in (0, 1], got {scale}")
        self.scale = float(scale)
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Re-seed from the episode seed."""
        self._rng = np.random.default_rng(
            None if seed is None else np.random.SeedSequence([int(seed), 0x5AFE])
        )

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A) uniform actions."""
        n = len(obs)
        return self._rng.uniform(-self.scale, self.scale, size=(n, self.action_dim))


def adversarial_axis(layout: Any, obs: NDArray, target: str) -> NDArray:
    """(n, 3) unit body-axis rotation vectors turning the nose toward ``target``.

    Args:
        layout: the observation layout.
        obs: (n, D) observations.
        target: ``"ground"`` or ``"obstacle"`` (nearest valid candidate; a zero
            vector when there is none).
    """
    att = layout.get(obs, "attitude")  # (n, 6): R_b^n[:, 0], R_b^n[:, 1]
    x_n, y_n = att[:, 0:3], att[:, 3:6]
    z_n = np.cross(x_n, y_n)
    n = len(obs)
    d_n = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (n, 3)).copy()
    if target == "obstacle":
        rel = layout.get(obs, "obstacle_rel")  # (n, K, 6), already 2^-8 scaled
        flags = layout.get(obs, "obstacle_flags")  # (n, K, 3): valid, is_uav, in_box
        p = rel[..., 0:3]
        dist = np.where(flags[..., 0] > 0.5, np.linalg.norm(p, axis=-1), np.inf)
        j = np.argmin(dist, axis=1)
        ok = np.isfinite(dist[np.arange(n), j])
        pj = p[np.arange(n), j]
        pj = pj / np.maximum(np.linalg.norm(pj, axis=1, keepdims=True), 1e-12)
        d_n = np.where(ok[:, None], pj, 0.0)  # nothing seen: zero action
    elif target != "ground":
        raise ValueError(
            f"adversarial target must be 'ground' or 'obstacle', got {target!r}"
        )
    d_b = np.stack(
        [np.sum(x_n * d_n, 1), np.sum(y_n * d_n, 1), np.sum(z_n * d_n, 1)], axis=1
    )
    axis = np.stack([np.zeros(n), -d_b[:, 2], d_b[:, 1]], axis=1)  # e_x cross d_b
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    return np.where(norm > 1e-9, axis / np.maximum(norm, 1e-12), 0.0)


class AdversarialResidualPolicy(ArrayPolicy):
    """Maximum residual rotation toward the ground or the nearest obstacle."""

    name = "adversarial"

    def __init__(self, env: Any, target: str = "ground") -> None:
        super().__init__(env)
        if target not in ("ground", "obstacle"):
            raise ValueError(
                f"adversarial: target must be 'ground' or 'obstacle', got {target!r}"
            )
        if self.layout is None:
            raise ValueError("adversarial: the env has no observation layout")
        self.target = target
        self.name = f"adversarial:{target}"

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A): the rotation in every residual slot, zero speed offset."""
        axis = adversarial_axis(self.layout, np.asarray(obs), self.target)
        n, A = len(obs), self.action_dim
        out = np.zeros((n, A))
        for r in range(A // 3):
            out[:, 3 * r : 3 * r + 3] = axis
        return out


# --------------------------------------------------------------------- registry


def _load_sb3(arg: str | None, env: Any) -> ArrayPolicy:
    if not arg:
        raise ValueError("policy 'sb3' needs a model path: 'sb3:path/to/model.zip'")
    algo, sep, rest = arg.partition(":")
    if sep and algo.lower() in _ALGOS:
        return SB3Policy(env, rest, algo.lower())
    return SB3Policy(env, arg)


def _load_random(arg: str | None, env: Any) -> ArrayPolicy:
    return RandomResidualPolicy(env, float(arg) if arg else 1.0)


def _load_adversarial(arg: str | None, env: Any) -> ArrayPolicy:
    return AdversarialResidualPolicy(env, arg or "ground")


#: name -> (loader, description): registered in the evaluation policy registry by
#: :mod:`.policies` (``sb3``, ``random_residual``, ``adversarial``).
LOADERS: dict[str, tuple[Any, str]] = {
    "sb3": (_load_sb3, "a saved stable-baselines3 model: sb3:PATH.zip"),
    "random_residual": (
        _load_random,
        "uniform random residual actions (random_residual[:SCALE])",
    ),
    "adversarial": (
        _load_adversarial,
        "max residual rotation toward the ground or nearest obstacle "
        "(adversarial:ground|obstacle)",
    ),
}


def policies_for(specs: Sequence[str], env: Any) -> list[ArrayPolicy]:
    """Build :class:`ArrayPolicy` objects from specs (``"zero"`` is the zero action)."""
    out: list[ArrayPolicy] = []
    for s in specs:
        name, _, arg = s.partition(":")
        if name in ("zero", "baseline"):
            out.append(_ZeroArray(env))
        elif name in LOADERS:
            out.append(LOADERS[name][0](arg or None, env))
        else:
            raise ValueError(
                f"unknown array policy {s!r}; known: zero, {list(LOADERS)}"
            )
    return out


class _ZeroArray(ArrayPolicy):
    name = "zero"

    def act_array(self, obs: NDArray) -> NDArray:
        return np.zeros((len(obs), self.action_dim))
