"""Checkpoints a training run resumes from (``python -m train --resume RUN_DIR``).

**SB3.** :func:`train.cli.train` learns in segments of ``checkpoint_every`` timesteps
(the whole run is one segment when that is 0). Before the first segment and after
every one it writes a complete checkpoint into ``RUN_DIR/checkpoints/``, each file
atomically (:mod:`uav_subsume_env._atomic`):

* ``<algo>_<n>_steps.zip`` (+ ``.json`` sidecar): the model with its optimiser
  state (``model.save``), loadable as the policy ``sb3:PATH`` like ``model.zip``;
* ``<algo>_replay_buffer_<n>_steps.pkl``: the replay buffer of an off-policy
  algorithm (SAC, TD3);
* ``<algo>_<n>_steps.resume.pkl``: the python, numpy and torch random states, the
  action space's generator, the segment index, the callbacks' state (evaluation
  history, best score, outcome window) and the env's counters;
* ``latest.json`` last: the manifest naming these files. A checkpoint exists when the
  manifest names it; a run killed while writing one resumes from the one before.
  The model files of every checkpoint stay; the replay buffer and the state file of
  the latest only (the run resumes from the latest).

The env's state is not saved: at the start of segment ``k`` every run, uninterrupted
or resumed, re-seeds and resets its vector env from ``(seed, k)``
(:func:`segment_seeds`; segment 0 uses ``seed + e`` as before), so a run killed at any
moment and resumed performs exactly the computation of an uninterrupted one and ends
with the same parameters, bit for bit (tested; on the CPU: CUDA kernels need not be
deterministic). The price: episodes in flight at a segment boundary are cut there
(bootstrapped from their last value, as a time limit would be).

**RLlib.** :mod:`train.rllib` writes ``checkpoints/latest.json`` after each
``checkpoints/step_<n>/`` Algorithm checkpoint; ``--resume`` restores the latest
into a freshly built algorithm and trains on to ``total_timesteps`` (not bit for bit).
"""

from __future__ import annotations

import json
import pickle
import random
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_path, atomic_write_text

__all__ = [
    "MANIFEST",
    "NotResumable",
    "read_run",
    "read_manifest",
    "write_manifest",
    "remove_leftovers",
    "segment_seeds",
    "rng_state",
    "set_rng_state",
    "save_sb3_checkpoint",
    "load_sb3_checkpoint",
]

#: The manifest of the latest complete checkpoint, in ``RUN_DIR/checkpoints/``.
MANIFEST = "latest.json"
SB3_FORMAT = "train.sb3-checkpoint/1"
RLLIB_FORMAT = "train.rllib-checkpoint/1"


class NotResumable(ValueError):
    """A run folder ``--resume`` cannot continue (the message is one line)."""


def start_run_dir(run_dir: Path, config: dict[str, Any], backend: str) -> None:
    """Make ``run_dir`` for a fresh run: write its ``config.json`` (``config`` with
    the ``backend``, which :func:`read_run` reads back) and remove the result and
    the checkpoint manifest a run before may have left there (the old result would
    mark the new run complete, the old manifest would resume the old run)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        run_dir / "config.json", json.dumps(dict(config, backend=backend), indent=2)
    )
    (run_dir / "result.json").unlink(missing_ok=True)
    (run_dir / "checkpoints" / MANIFEST).unlink(missing_ok=True)


def _read_object(path: Path, run_dir: str | Path, what: str) -> dict[str, Any]:
    """The JSON object in ``path``, or a one-line :class:`NotResumable` naming
    ``what`` is missing or unreadable."""
    if not path.is_file():
        raise NotResumable(f"{run_dir} holds no resumable run (no {what})")
    try:
        doc = json.loads(path.read_text())
    except ValueError as e:
        raise NotResumable(f"{path}: unreadable {what} ({e})") from None
    if not isinstance(doc, dict):
        raise NotResumable(f"{path}: unreadable {what} (not an object)")
    return doc


def read_run(run_dir: str | Path) -> tuple[dict[str, Any], str]:
    """The run config and backend recorded in ``run_dir/config.json``.

    Raises:
        NotResumable: no such folder, no ``config.json``, an unreadable one, or a
            backend without resume (benchmarl).
    """
    run_dir = Path(run_dir)
    cfg = _read_object(run_dir / "config.json", run_dir, "run config")
    backend = cfg.pop("backend", "sb3")
    if backend not in ("sb3", "rllib"):
        raise NotResumable(
            f"{run_dir} is a {backend} run; --resume continues sb3 and rllib runs"
        )
    return cfg, backend


def read_manifest(run_dir: str | Path, fmt: str) -> dict[str, Any]:
    """The latest checkpoint's manifest (``checkpoints/latest.json``).

    Raises:
        NotResumable: none, an unreadable one, or another backend's.
    """
    path = Path(run_dir) / "checkpoints" / MANIFEST
    if not path.is_file():
        raise NotResumable(f"{run_dir} holds no resumable run (no checkpoint)")
    man = _read_object(path, run_dir, "checkpoint manifest")
    if man.get("format") != fmt:
        raise NotResumable(f"{path}: not a {fmt} manifest")
    return man


def write_manifest(run_dir: str | Path, manifest: dict[str, Any]) -> Path:
    """Write ``checkpoints/latest.json`` atomically (the checkpoint's last file)."""
    path = Path(run_dir) / "checkpoints" / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps(manifest, indent=2) + "\n")


#: Temporary names a killed writer can leave: ``_atomic``'s ``.<stem>.<pid>.<hex>.tmp
#: <suffix>`` files and ``.tmp`` / ``.old`` folders (:func:`~uav_subsume_env._atomic.
#: atomic_folder`).
_LEFTOVER = re.compile(r"^\..+\.\d+\.[0-9a-f]{8}\.(tmp|old)(\..*)?$")


def remove_leftovers(run_dir: str | Path) -> list[Path]:
    """Remove the temporary files and folders a killed run left in ``run_dir``,
    its ``checkpoints/`` and ``eval/`` (never a finished file); returns them."""
    gone, run_dir = [], Path(run_dir)
    for folder in (run_dir, run_dir / "checkpoints", run_dir / "eval"):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if _LEFTOVER.match(p.name):
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
                gone.append(p)
    return gone


def segment_seeds(seed: int, segment: int, n_envs: int) -> list[int]:
    """The env seeds of segment ``segment``: ``seed + e`` for segment 0 (a run's
    first reset, as without segments), else drawn from ``SeedSequence([seed, k])``."""
    if segment == 0:
        return [int(seed) + e for e in range(n_envs)]
    ss = np.random.SeedSequence([int(seed), int(segment)])
    return [int(s) for s in ss.generate_state(n_envs, np.uint32)]


def rng_state() -> dict[str, Any]:
    """The python, numpy and torch (CPU and CUDA) global random states."""
    import torch

    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - the global one SB3 uses
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`rng_state`'s dict."""
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _names(algo: str, steps: int) -> dict[str, str]:
    return {
        "model": f"{algo}_{steps}_steps.zip",
        "replay_buffer": f"{algo}_replay_buffer_{steps}_steps.pkl",
        "state": f"{algo}_{steps}_steps.resume.pkl",
    }


def save_sb3_checkpoint(
    model: Any,
    run_dir: str | Path,
    algo: str,
    meta: dict[str, Any],
    state: dict[str, Any],
) -> Path:
    """Write a complete SB3 checkpoint at ``model.num_timesteps`` (see the module
    docstring); ``state`` (segment, callbacks, counters) gets the random states
    added. Returns the manifest's path."""
    from .callbacks import save_model

    run_dir = Path(run_dir)
    folder = run_dir / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    steps = int(model.num_timesteps)
    names = _names(algo, steps)
    old: dict[str, Any] = {}
    if (folder / MANIFEST).is_file():
        try:
            old = read_manifest(run_dir, SB3_FORMAT)
        except NotResumable:
            old = {}
    save_model(model, folder / names["model"], meta)
    if getattr(model, "replay_buffer", None) is not None:
        with atomic_path(folder / names["replay_buffer"]) as tmp:
            model.save_replay_buffer(tmp)
    else:
        names.pop("replay_buffer")
    full = dict(state, timesteps=steps, rng=rng_state())
    full["action_space_rng"] = model.action_space.np_random.bit_generator.state
    with atomic_path(folder / names["state"]) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump(full, f, protocol=pickle.HIGHEST_PROTOCOL)
    path = write_manifest(
        run_dir,
        {
            "format": SB3_FORMAT,
            "timesteps": steps,
            "segment": int(state["segment"]),
            **names,
        },
    )
    for key in ("replay_buffer", "state"):  # only the latest checkpoint resumes
        name = old.get(key)
        if name and name != names.get(key):
            (folder / name).unlink(missing_ok=True)
    return path


def load_sb3_checkpoint(
    run_dir: str | Path, algo: str, venv: Any, device: str
) -> tuple[Any, dict[str, Any]]:
    """The model (on ``venv``) and the state of the latest SB3 checkpoint. The random
    states are not applied yet: call :func:`set_rng_state` (and restore the action
    space's generator) once everything that draws from them is built.

    Raises:
        NotResumable: no checkpoint, or a file of it missing.
    """
    import stable_baselines3 as sb3

    run_dir = Path(run_dir)
    man = read_manifest(run_dir, SB3_FORMAT)
    folder = run_dir / "checkpoints"
    for key in ("model", "state", "replay_buffer"):
        name = man.get(key)
        if name is not None and not (folder / name).is_file():
            raise NotResumable(f"{folder / MANIFEST}: its {key} file {name} is missing")
    model = getattr(sb3, algo.upper()).load(
        str(folder / man["model"]), env=venv, device=device
    )
    if man.get("replay_buffer"):
        model.load_replay_buffer(str(folder / man["replay_buffer"]))
    with open(folder / man["state"], "rb") as f:
        state = pickle.load(f)
    return model, state
