"""A BenchMARL checkpoint as an evaluation policy: ``"benchmarl:PATH"`` (``[marl]``).

``PATH`` is any of

* a run folder of ``python -m train --backend benchmarl`` (its ``model.json``
  manifest names the final checkpoint);
* a BenchMARL experiment folder (``config.pkl`` and ``checkpoints/checkpoint_*.pt``:
  the checkpoint of the most frames is taken);
* a checkpoint file ``.../checkpoints/checkpoint_<frames>.pt`` itself (its
  experiment's ``config.pkl`` is two folders up, as BenchMARL lays them out).

Only the policy is restored, on CPU, without BenchMARL's ``Experiment`` (no
collectors, loggers or replay buffers): the algorithm, model and experiment configs
and the task are read from ``config.pkl``, the task builds one env to give the
specs, the algorithm builds its loss module for each agent group, the checkpoint's
``loss_<group>`` state is loaded into it, and the group's policy is the algorithm's
``get_policy_for_loss(group)`` (it shares its parameters with the loss). Actions are
deterministic (TorchRL's ``ExplorationType.DETERMINISTIC``: the mode of MAPPO's,
IPPO's and MASAC's tanh-normal), clipped to the action Box.

The policy acts for all live agents in one forward pass. Live agents sit at their
index in the trained group (finished ones are zero rows, as in training); an env with
other agent names (e.g. more UAVs) works when the policy parameters are shared
between agents (BenchMARL's default ``share_policy_params``): agents then go
through in chunks of the group's size. Both ``config.pkl`` and the checkpoint are
pickles: load only runs you trust.
"""

from __future__ import annotations

import json
import pickle
import re
import types
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .learned import ArrayPolicy, warn_other_layers

__all__ = [
    "MANIFEST",
    "MANIFEST_FORMAT",
    "BenchMARLPolicy",
    "find_checkpoint",
    "load_benchmarl_policy",
]

#: The manifest ``train --backend benchmarl`` writes into its run folder.
MANIFEST = "model.json"
#: Its ``format`` entry.
MANIFEST_FORMAT = "uav_subsume_env.benchmarl/1"

_CKPT = re.compile(r"checkpoint_(\d+)\.pt$")
_WHAT = (
    "pass a run folder of 'train --backend benchmarl', a BenchMARL experiment "
    "folder or a checkpoint_<frames>.pt file"
)


def _latest(folder: Path) -> Path | None:
    found = [
        (int(m.group(1)), p)
        for p in (folder / "checkpoints").glob("checkpoint_*.pt")
        if (m := _CKPT.search(p.name))
    ]
    return max(found)[1] if found else None


def find_checkpoint(path: str | Path) -> tuple[Path, Path, dict[str, Any]]:
    """The checkpoint file, its experiment folder and the run's manifest.

    Returns:
        ``(checkpoint, experiment_dir, manifest)``; ``manifest`` is ``{}`` unless
        ``path`` is a run folder of ``train --backend benchmarl``.

    Raises:
        ValueError: nothing at ``path``, or no checkpoint or ``config.pkl`` in it.
    """
    p = Path(path)
    manifest: dict[str, Any] = {}
    if p.is_file():
        if not _CKPT.search(p.name):
            raise ValueError(
                f"benchmarl policy: {str(path)!r} is not a checkpoint_<frames>.pt "
                f"file ({_WHAT})"
            )
        ckpt, exp = p, p.parent.parent
    elif p.is_dir():
        if (p / MANIFEST).is_file():
            try:
                manifest = json.loads((p / MANIFEST).read_text())
            except (OSError, ValueError) as e:
                raise ValueError(
                    f"benchmarl policy: unreadable {MANIFEST} in {str(path)!r}: {e}"
                ) from None
            if manifest.get("format") != MANIFEST_FORMAT:
                raise ValueError(
                    f"benchmarl policy: {p / MANIFEST} is not a BenchMARL run's "
                    f"manifest (format {manifest.get('format')!r}, expected "
                    f"{MANIFEST_FORMAT!r})"
                )
            ckpt = p / str(manifest.get("checkpoint", ""))
            if not ckpt.is_file():
                raise ValueError(
                    f"benchmarl policy: the checkpoint {str(ckpt)!r} named by "
                    f"{p / MANIFEST} is missing"
                )
            exp = ckpt.parent.parent
        elif (p / "config.pkl").is_file():
            latest = _latest(p)
            if latest is None:
                raise ValueError(
                    f"benchmarl policy: no checkpoint in {str(path)!r} (no "
                    "checkpoints/checkpoint_<frames>.pt; train with "
                    "checkpoint_at_end or a checkpoint_interval)"
                )
            ckpt, exp = latest, p
        else:
            raise ValueError(
                f"benchmarl policy: no checkpoint in {str(path)!r} (no {MANIFEST}, "
                f"no config.pkl; {_WHAT})"
            )
    else:
        raise ValueError(f"benchmarl policy: nothing at {str(path)!r} ({_WHAT})")
    if not (exp / "config.pkl").is_file():
        raise ValueError(
            f"benchmarl policy: no config.pkl in {str(exp)!r}, the experiment "
            f"folder of {str(ckpt)!r}"
        )
    return ckpt, exp, manifest


def _read_config(exp: Path) -> dict[str, Any]:
    """The pickled configs of ``config.pkl`` (BenchMARL's order; callbacks unread)."""
    names = (
        "task",
        "task_config",
        "algorithm_config",
        "model_config",
        "seed",
        "experiment_config",
        "critic_model_config",
    )
    out: dict[str, Any] = {}
    try:
        with open(exp / "config.pkl", "rb") as f:
            for n in names:
                out[n] = pickle.load(f)
    except Exception as e:
        raise ValueError(
            f"benchmarl policy: could not read {exp / 'config.pkl'}: "
            f"{type(e).__name__}: {e}"
        ) from None
    out["task"].config = out["task_config"]
    return out


def _import_marl() -> Any:
    try:
        import benchmarl.algorithms  # noqa: F401
        import torch
        import torchrl  # noqa: F401
    except ImportError as e:
        raise ValueError(
            "policy 'benchmarl' needs BenchMARL, TorchRL and torch (the [marl] "
            f"extra: pip install torch==<your torch> -e '.[marl]'); {e}"
        ) from None
    return torch


class BenchMARLPolicy(ArrayPolicy):
    """A restored BenchMARL policy acting for all live agents in one forward pass.

    The forward pass runs on one torch thread (the count is put back after it): a
    group-sized MLP gains nothing from more, and with two, torch's OpenMP worker
    spins between the passes on the cores the simulator steps on (2 episodes of
    300 steps took 28 s instead of 4 s on the 2-core development machine).

    Args:
        env: the env it acts in (spaces are checked against the policy's).
        path: see the module docstring.
    """

    name = "benchmarl"

    def __init__(self, env: Any, path: str | Path) -> None:
        super().__init__(env)
        torch = _import_marl()
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        self._torch, self._td_cls = torch, TensorDict
        self._exploration = lambda: set_exploration_type(ExplorationType.DETERMINISTIC)
        self.path = str(path)
        self.checkpoint, self.experiment_dir, self.manifest = find_checkpoint(path)
        cfg = _read_config(self.experiment_dir)
        self.task = cfg["task"]
        self.algorithm_config = cfg["algorithm_config"]
        exp_cfg = cfg["experiment_config"]
        exp_cfg.train_device = exp_cfg.sampling_device = "cpu"
        exp_cfg.buffer_device = "cpu"
        try:
            probe = self.task.get_env_fun(
                num_envs=1, continuous_actions=True, seed=0, device="cpu"
            )()
        except Exception as e:
            raise ValueError(
                f"benchmarl policy {self.path}: could not build the task's env "
                f"({self.task}): {type(e).__name__}: {e}"
            ) from None
        try:
            stub = types.SimpleNamespace(
                config=exp_cfg,
                model_config=cfg["model_config"],
                critic_model_config=cfg["critic_model_config"],
                algorithm_config=self.algorithm_config,
                on_policy=self.algorithm_config.on_policy(),
                group_map=self.task.group_map(probe),
                observation_spec=self.task.observation_spec(probe),
                action_spec=self.task.action_spec(probe),
                state_spec=self.task.state_spec(probe),
                action_mask_spec=self.task.action_mask_spec(probe),
                folder_name=self.experiment_dir,
            )
        finally:
            probe.close()
        if len(stub.group_map) != 1:
            raise ValueError(
                f"benchmarl policy {self.path}: the task has groups "
                f"{sorted(stub.group_map)}; this policy drives one group of agents"
            )
        ((self.group, group_agents),) = stub.group_map.items()
        self.group_agents = list(group_agents)
        self._slot = {a: i for i, a in enumerate(self.group_agents)}
        self.share_params = bool(exp_cfg.share_policy_params)
        try:
            state = torch.load(self.checkpoint, map_location="cpu", weights_only=False)
            algorithm = self.algorithm_config.get_algorithm(experiment=stub)
            loss = algorithm.get_loss_and_updater(self.group)[0]
            loss.load_state_dict(state[f"loss_{self.group}"])
            self.module = algorithm.get_policy_for_loss(self.group)
        except Exception as e:
            raise ValueError(
                f"benchmarl policy: could not restore the policy of "
                f"{str(self.checkpoint)!r}: {type(e).__name__}: {e}"
            ) from None
        self.module.eval()
        self.frames = int(state.get("state", {}).get("total_frames", 0))
        obs_spec = stub.observation_spec[self.group, "observation"]
        act_spec = stub.action_spec[self.group, "action"]
        self._obs_dim = int(obs_spec.shape[-1])
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        eo = base.observation_space(self.agents[0])
        if tuple(eo.shape) != (self._obs_dim,):
            raise ValueError(
                f"benchmarl policy {self.path}: trained on observations of shape "
                f"({self._obs_dim},), the env's are {eo.shape} (different scenario, "
                "layers or options?)"
            )
        if tuple(act_spec.shape[-1:]) != tuple(self.action_space.shape):
            raise ValueError(
                f"benchmarl policy {self.path}: trained actions have shape "
                f"{tuple(act_spec.shape[-1:])}, the env's {self.action_space.shape}"
            )
        self._low = np.asarray(self.action_space.low, np.float64)
        self._high = np.asarray(self.action_space.high, np.float64)
        trained = self.manifest.get("layers") or dict(
            self.task.config.get("overrides") or {}
        ).get("layers")
        warn_other_layers("benchmarl", self.path, trained, base)

    def _forward(self, rows: NDArray) -> NDArray:
        """(N, A) actions of one group-sized (N, D) block."""
        torch = self._torch
        n = len(self.group_agents)
        obs = torch.as_tensor(np.asarray(rows, np.float32))
        td = self._td_cls(
            {self.group: self._td_cls({"observation": obs}, batch_size=[n])},
            batch_size=[],
        )
        threads = torch.get_num_threads()
        try:
            if threads != 1:  # see the class docstring
                torch.set_num_threads(1)
            with torch.no_grad(), self._exploration():
                out = self.module(td)
        finally:
            if threads != 1:
                torch.set_num_threads(threads)
        return out.get((self.group, "action")).cpu().numpy().astype(np.float64)

    def act_array(self, obs: NDArray) -> NDArray:
        """(n, A) actions for (n, D) observations, ``n`` of any size when the
        policy's parameters are shared (in blocks of the group's size), else
        exactly the group's size."""
        obs = np.asarray(obs, np.float32).reshape(len(obs), -1)
        n, size = len(obs), len(self.group_agents)
        if n != size and not self.share_params:
            raise ValueError(
                f"benchmarl policy {self.path}: one network per agent "
                f"({size} agents, share_policy_params off) cannot act for {n}"
            )
        out = np.zeros((n, self.action_dim))
        for start in range(0, n, size):
            block = np.zeros((size, self._obs_dim), np.float32)
            part = obs[start : start + size]
            block[: len(part)] = part
            out[start : start + len(part)] = self._forward(block)[: len(part)]
        return np.clip(out, self._low, self._high)

    def act(self, observations: Any) -> dict[str, Any]:
        """Actions of the live agents: at their trained slot when every name is
        one of the trained group's, else as :meth:`act_array` blocks."""
        if not observations:
            return {}
        names = list(observations)
        if not all(a in self._slot for a in names):
            return super().act(observations)
        block = np.zeros((len(self.group_agents), self._obs_dim), np.float32)
        for a in names:
            block[self._slot[a]] = np.asarray(observations[a], np.float32)
        acts = np.clip(self._forward(block), self._low, self._high)
        acts = acts.astype(self._dtype)
        return {a: acts[self._slot[a]] for a in names}


def load_benchmarl_policy(arg: str | None, env: Any) -> BenchMARLPolicy:
    """Loader of the ``"benchmarl:PATH"`` policy spec."""
    if not arg:
        raise ValueError(
            "policy 'benchmarl' needs a run: 'benchmarl:runs/<run>' or "
            "'benchmarl:path/to/checkpoint_<frames>.pt'"
        )
    return BenchMARLPolicy(env, arg)
