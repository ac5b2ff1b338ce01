"""An RLlib checkpoint as an evaluation policy: ``"rllib:PATH"`` (``[ray]`` extra).

``PATH`` is any of

* a run folder of ``python -m train --backend rllib`` (its final ``checkpoint/``);
* an RLlib Algorithm checkpoint (``algo.save_to_path``: the RLModule is read from
  ``learner_group/learner/rl_module/<module id>``);
* an RLModule checkpoint folder itself (``.../rl_module/<module id>``).

Only the RLModule is restored (``RLModule.from_checkpoint``, no Algorithm, no env
runners, no Ray cluster), on CPU. The module id is ``shared_policy`` (the one
policy that ``train --backend rllib`` shares between all UAVs), else the only module
of the checkpoint. Actions are deterministic: the mean of the module's action
distribution (``to_deterministic()`` of ``forward_inference``'s
``action_dist_inputs``), then mapped to the action Box as RLlib's own
``module_to_env`` pipeline does: with ``normalize_actions`` (RLlib's default) the
mean is clipped to [-1, 1] and scaled to ``[low, high]``; with only
``clip_actions`` it is clipped to ``[low, high]``. Those two flags, the scenario and
the layers come from the ``uav_policy.json`` sidecar that ``train --backend rllib``
writes into each checkpoint (RLlib's defaults when it is missing). Checkpoints whose
env-to-module pipeline transforms observations (e.g. a mean/std filter) are not
supported: the module sees the raw observation here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uav_subsume_env.envs.rllib import SHARED_POLICY_ID

from .learned import ArrayPolicy, warn_other_layers

__all__ = [
    "SIDECAR",
    "SHARED_POLICY_ID",
    "RLlibPolicy",
    "find_module_dir",
    "load_rllib_policy",
]

#: Name of the sidecar JSON written into each checkpoint by ``train/rllib.py``.
SIDECAR = "uav_policy.json"

_MODULE_SUBDIR = Path("learner_group") / "learner" / "rl_module"


def _is_module_dir(p: Path) -> bool:
    return (p / "class_and_ctor_args.pkl").is_file() and any(
        c.name.startswith("module_state") for c in p.iterdir()
    )


def _pick(multi: Path, where: str) -> Path:
    subs = sorted(c for c in multi.iterdir() if c.is_dir() and _is_module_dir(c))
    if not subs:
        raise ValueError(f"rllib policy: no RLModule in {where}")
    names = [c.name for c in subs]
    if SHARED_POLICY_ID in names:
        return multi / SHARED_POLICY_ID
    if len(subs) == 1:
        return subs[0]
    raise ValueError(
        f"rllib policy: {where} holds several modules {names}; pass the module's own "
        f"folder, e.g. rllib:{multi / names[0]}"
    )


def find_module_dir(path: str | Path) -> tuple[Path, Path | None]:
    """The RLModule folder of ``path`` and the checkpoint folder holding it.

    Returns:
        ``(module_dir, checkpoint_dir)``; ``checkpoint_dir`` is None when ``path``
        is a bare RLModule folder.

    Raises:
        ValueError: no such folder, or no RLModule found in it.
    """
    p = Path(path)
    if not p.is_dir():
        raise ValueError(
            f"rllib policy: no checkpoint folder at {str(path)!r} (pass a run folder "
            "of 'train --backend rllib', an RLlib checkpoint or an RLModule folder)"
        )
    if (p / "checkpoint" / _MODULE_SUBDIR).is_dir():  # a run folder
        p = p / "checkpoint"
    if (p / _MODULE_SUBDIR).is_dir():  # an Algorithm checkpoint
        return _pick(p / _MODULE_SUBDIR, str(p)), p
    if _is_module_dir(p):
        if p.parent.name == "rl_module" and p.parent.parent.name == "learner":
            return p, p.parent.parent.parent.parent
        return p, None
    if p.name == "rl_module":
        return _pick(p, str(p)), None
    raise ValueError(
        f"rllib policy: {str(path)!r} is not an RLlib checkpoint (no "
        f"{_MODULE_SUBDIR.as_posix()}/ and no RLModule state in it)"
    )


def _sidecar(module_dir: Path, ckpt_dir: Path | None) -> dict[str, Any]:
    for d in (ckpt_dir, module_dir):
        if d is not None and (d / SIDECAR).is_file():
            try:
                return json.loads((d / SIDECAR).read_text())
            except (OSError, ValueError):
                return {}
    return {}


class RLlibPolicy(ArrayPolicy):
    """A restored RLlib RLModule acting for all live agents in one forward pass.

    Args:
        env: the env it acts in (spaces are checked against the module's).
        path: see the module docstring.
    """

    name = "rllib"

    def __init__(self, env: Any, path: str | Path) -> None:
        super().__init__(env)
        self.module_dir, self.checkpoint_dir = find_module_dir(path)
        self.path = str(path)
        self.meta = _sidecar(self.module_dir, self.checkpoint_dir)
        try:
            import torch
            from ray.rllib.core.rl_module.rl_module import RLModule
        except ImportError as e:
            raise ValueError(
                "policy 'rllib' needs Ray RLlib and torch: pip install -e '.[ray]' "
                f"({e})"
            ) from None
        self._torch = torch
        try:
            self.module = RLModule.from_checkpoint(str(self.module_dir))
        except Exception as e:
            raise ValueError(
                f"rllib policy: could not restore the RLModule in "
                f"{str(self.module_dir)!r}: {type(e).__name__}: {e}"
            ) from None
        self.module.eval()
        self._dist_cls = self.module.get_inference_action_dist_cls()
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        eo = base.observation_space(self.agents[0])
        mo = self.module.observation_space
        ma = self.module.action_space
        if mo is not None and tuple(mo.shape) != tuple(eo.shape):
            raise ValueError(
                f"rllib policy {self.path}: module observations have shape "
                f"{mo.shape}, the env's {eo.shape} (different scenario, layers or "
                "options?)"
            )
        if ma is not None and tuple(ma.shape) != tuple(self.action_space.shape):
            raise ValueError(
                f"rllib policy {self.path}: module actions have shape {ma.shape}, the "
                f"env's {self.action_space.shape}"
            )
        self.normalize_actions = bool(self.meta.get("normalize_actions", True))
        self.clip_actions = bool(self.meta.get("clip_actions", False))
        self._low = np.asarray(self.action_space.low, np.float64)
        self._high = np.asarray(self.action_space.high, np.float64)
        warn_other_layers("rllib", self.path, self.meta.get("layers"), base)

    def mean_action(self, obs: NDArray) -> NDArray:
        """(n, A) means of the module's action distribution (module space)."""
        torch = self._torch
        with torch.no_grad():
            batch = {"obs": torch.as_tensor(np.asarray(obs, np.float32))}
            out = self.module.forward_inference(batch)
            dist = self._dist_cls.from_logits(out["action_dist_inputs"])
            a = dist.to_deterministic().sample()
        return np.asarray(a.cpu().numpy(), np.float64).reshape(len(obs), -1)

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A) env actions: the distribution mean mapped as RLlib maps it."""
        a = self.mean_action(obs)
        if self.normalize_actions:
            a = self._low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (
                self._high - self._low
            )
        elif self.clip_actions:
            a = np.clip(a, self._low, self._high)
        return a


def load_rllib_policy(arg: str | None, env: Any) -> RLlibPolicy:
    """Loader of the ``"rllib:PATH"`` policy spec."""
    if not arg:
        raise ValueError(
            "policy 'rllib' needs a checkpoint: 'rllib:runs/<run>' or "
            "'rllib:path/to/checkpoint'"
        )
    return RLlibPolicy(env, arg)
