"""Training that survives interruption (issue 15): real ``python -m train`` runs
killed with SIGKILL at random moments and resumed with ``--resume`` end with the
parameters, optimiser state, replay buffer and evaluation history of an
uninterrupted run, bit for bit; TensorBoard goes on in the same run folder; folders
that hold no resumable run are one-line errors."""

from __future__ import annotations

import json
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # train/ runs from a checkout

from train.cli import main  # noqa: E402

#: The cheapest runs that still cross several checkpoints: trap, 2 envs, 3 s
#: episodes, a 16x16 net; 8 segments of 128 timesteps.
COMMON = [
    "--n-envs",
    "2",
    "--checkpoint-every",
    "128",
    "--final-eval-episodes",
    "0",
    "--device",
    "cpu",
    "--no-progress",
    "-v",
    "0",
    "--set",
    "env.overrides.time_limit=3.0",
    "--set",
    "algo_kwargs.policy_kwargs.net_arch=[16, 16]",
]
ARGS = {
    "ppo": [
        "--config",
        str(ROOT / "train" / "configs" / "trap_escape_ppo.toml"),
        "--total-timesteps",
        "1024",
        "--eval-every",
        "512",
        "--eval-episodes",
        "1",
        *COMMON,
        "--set",
        "algo_kwargs.n_steps=32",
        "--set",
        "algo_kwargs.batch_size=64",
        "--set",
        "algo_kwargs.n_epochs=2",
        "--set",
        "eval.overrides.time_limit=3.0",
    ],
    "sac": [
        "--config",
        str(ROOT / "train" / "configs" / "trap_escape_sac.toml"),
        "--total-timesteps",
        "768",
        "--eval-every",
        "0",
        *COMMON,
        "--set",
        "algo_kwargs.learning_starts=64",
        "--set",
        "algo_kwargs.buffer_size=2000",
        "--set",
        "algo_kwargs.batch_size=32",
        "--set",
        "algo_kwargs.gradient_steps=1",
    ],
}


def _train(algo: str, run_dir: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "train", *ARGS[algo], "--run-dir", str(run_dir)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _manifest(run_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    except (OSError, ValueError):
        return None


def _kill_at_random(algo: str, run_dir: Path, rng: random.Random, span: float):
    """Start a run, SIGKILL it ``uniform(0, span)`` s after its first checkpoint;
    returns the timesteps of the checkpoint it resumes from, or None when it had
    finished before the kill."""
    proc = _train(algo, run_dir)
    t0 = time.monotonic()
    while _manifest(run_dir) is None:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() - t0 < 300, "no first checkpoint"
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, span))
    if proc.poll() is not None:
        return None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    if (run_dir / "result.json").exists():  # killed on its way out
        return None
    return _manifest(run_dir)["timesteps"]


def _load(algo: str, path: Path):
    import stable_baselines3 as sb3

    return getattr(sb3, algo.upper()).load(str(path), device="cpu")


def _assert_same_tensors(a: Any, b: Any, where: str) -> int:
    """``a == b`` for nested dicts/lists of tensors (torch.equal) and plain values;
    returns the number of tensors compared."""
    import torch

    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
        return 1
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        return sum(_assert_same_tensors(a[k], b[k], f"{where}.{k}") for k in a)
    if isinstance(a, list | tuple):
        assert len(a) == len(b), where
        return sum(
            _assert_same_tensors(x, y, f"{where}[{i}]")
            for i, (x, y) in enumerate(zip(a, b))
        )
    assert a == b, where
    return 0


def _assert_same_run(algo: str, ref: Path, got: Path) -> int:
    """The final model, its optimiser state (and SAC's entropy coefficient and
    replay buffer, PPO's evaluation history) equal; returns the tensors compared."""
    a, b = _load(algo, ref / "model.zip"), _load(algo, got / "model.zip")
    assert a.num_timesteps == b.num_timesteps and a._n_updates == b._n_updates
    n = _assert_same_tensors(a.policy.state_dict(), b.policy.state_dict(), "policy")
    # every optimiser: policy.optimizer (PPO), actor/critic/ent_coef (SAC)
    n += _assert_same_tensors(a.get_parameters(), b.get_parameters(), "params")
    if algo == "sac":
        n += _assert_same_tensors(a.log_ent_coef, b.log_ent_coef, "log_ent_coef")
        bufs = []
        for run in (ref, got):
            man = _manifest(run)
            with open(run / "checkpoints" / man["replay_buffer"], "rb") as f:
                bufs.append(pickle.load(f))
        x, y = bufs
        assert (x.pos, x.full) == (y.pos, y.full)
        for k in ("observations", "next_observations", "actions", "rewards", "dones"):
            assert np.array_equal(getattr(x, k), getattr(y, k)), k
    else:
        rows = []
        for run in (ref, got):
            lines = (run / "eval" / "history.jsonl").read_text().splitlines()
            rows.append([{**json.loads(s), "wall_s": None} for s in lines])
        assert rows[0] == rows[1] and len(rows[0]) == 2
    return n


def _tb_steps(run_dir: Path, algo: str) -> list[int]:
    """The steps of every scalar in ``run_dir/tb`` (which must hold one run)."""
    from tensorboard.backend.event_processing.event_accumulator import (
        EventAccumulator,
    )

    runs = sorted(p.name for p in (run_dir / "tb").iterdir())
    assert runs == [f"{algo}_1"], runs  # one TensorBoard run, resumed or not
    steps: set[int] = set()
    for ev in (run_dir / "tb" / runs[0]).glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            steps.update(e.step for e in acc.Scalars(tag))
    return sorted(steps)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, Path]:
    """Uninterrupted runs (in this process), one per algorithm, and their time."""
    refs = {}
    for algo in ARGS:
        run = tmp_path_factory.mktemp(f"ref_{algo}")
        assert main([*ARGS[algo], "--run-dir", str(run)]) == 0
        refs[algo] = run
    return refs


@pytest.mark.parametrize(
    ("algo", "kills"),
    [
        ("ppo", 3),
        ("sac", 2),
        pytest.param("ppo", 10, marks=pytest.mark.slow),
        pytest.param("sac", 10, marks=pytest.mark.slow),
    ],
)
def test_killed_run_resumes_bit_for_bit(algo, kills, reference, tmp_path, capsys):
    """``kills`` runs, each SIGKILLed at a random moment after its first
    checkpoint and resumed with ``--resume``: the final parameters and optimiser
    state equal the uninterrupted run's (torch.equal on every tensor)."""
    ref = reference[algo]
    seed = random.SystemRandom().randrange(2**32)
    rng = random.Random(seed)
    wall = json.loads((ref / "result.json").read_text())["train_wall_s"]
    span, at = max(0.5, 1.5 * wall), []
    while len(at) < kills:
        run = tmp_path / f"run{len(at)}_{rng.randrange(10**6)}"
        steps = _kill_at_random(algo, run, rng, span)
        if steps is None:  # finished before the kill: kill sooner
            span *= 0.5
            continue
        at.append(steps)
        assert main(["--resume", str(run)]) == 0, f"seed {seed}"
        result = json.loads((run / "result.json").read_text())
        total = json.loads((ref / "result.json").read_text())["timesteps"]
        assert result["resumed_at"] == steps and result["timesteps"] == total
        n = _assert_same_run(algo, ref, run)
        assert n > 10, n
        # TensorBoard: the killed and the resumed process wrote into one run
        # folder, together at every step of the uninterrupted run's
        assert _tb_steps(run, algo) == _tb_steps(ref, algo), seed
    capsys.readouterr()
    print(f"{algo}: killed at checkpoints {at} (random seed {seed})")


def test_kill_while_writing_a_checkpoint(reference, tmp_path):
    """SIGKILL the moment a checkpoint's temporary file appears (the model zip, the
    state or the manifest being written): the run resumes from the checkpoint
    before and still ends bit for bit."""
    run = tmp_path / "run"
    proc = _train("ppo", run)
    folder = run / "checkpoints"
    t0, caught = time.monotonic(), None
    while proc.poll() is None and time.monotonic() - t0 < 300:
        if _manifest(run) is not None and folder.is_dir():
            tmp = [p.name for p in folder.iterdir() if ".tmp" in p.name]
            if tmp:
                os.kill(proc.pid, signal.SIGKILL)
                caught = tmp
                break
        time.sleep(0.001)
    proc.wait()
    if caught is None:
        pytest.skip("the run wrote every checkpoint between two polls")
    assert main(["--resume", str(run)]) == 0
    assert not [p for p in folder.iterdir() if ".tmp" in p.name]  # cleaned up
    _assert_same_run("ppo", reference["ppo"], run)


def test_resume_of_a_finished_run_says_so(reference, capsys):
    ref = reference["ppo"]
    before = (ref / "model.zip").read_bytes()
    assert main(["--resume", str(ref)]) == 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "is complete (1024 of 1024 timesteps" in err
    assert (ref / "model.zip").read_bytes() == before


def test_resume_one_line_errors(reference, tmp_path, capsys):
    def err(argv: list[str]) -> str:
        assert main(argv) == 2
        msg = capsys.readouterr().err.strip()
        assert "\n" not in msg and msg.startswith("error: "), msg
        return msg

    empty = tmp_path / "empty"
    empty.mkdir()
    assert err(["--resume", str(empty)]) == (
        f"error: {empty} holds no resumable run (no run config)"
    )
    assert "no run config" in err(["--resume", str(tmp_path / "missing")])
    started = tmp_path / "started"  # killed before its first checkpoint
    started.mkdir()
    cfg = json.loads((reference["ppo"] / "config.json").read_text())
    (started / "config.json").write_text(json.dumps(cfg))
    assert err(["--resume", str(started)]) == (
        f"error: {started} holds no resumable run (no checkpoint)"
    )
    msg = err(["--resume", str(started), "--seed", "4", "--set", "seed=4"])
    assert "--seed, --set: --resume continues" in msg
    assert "is a sb3 run, not rllib" in err(
        ["--resume", str(started), "--backend", "rllib"]
    )
    assert "need --backend rllib" in err(
        ["--resume", str(started), "--num-env-runners", "2"]
    )
    marl = tmp_path / "marl"
    marl.mkdir()
    (marl / "config.json").write_text(json.dumps({"backend": "benchmarl"}))
    assert "is a benchmarl run; --resume continues sb3 and rllib" in err(
        ["--resume", str(marl)]
    )
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{")
    assert "unreadable run config" in err(["--resume", str(bad)])


def test_resume_error_from_the_command_line(tmp_path):
    """``python -m train --resume EMPTY``: exit code 2, one line, no traceback."""
    empty = tmp_path / "empty"
    empty.mkdir()
    p = subprocess.run(
        [sys.executable, "-m", "train", "--resume", str(empty)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2
    assert p.stderr.strip() == f"error: {empty} holds no resumable run (no run config)"


def test_optimize_memory_usage_is_refused(tmp_path, capsys):
    argv = [*ARGS["sac"], "--run-dir", str(tmp_path / "r")]
    assert main([*argv, "--set", "algo_kwargs.optimize_memory_usage=true"]) == 2
    assert "optimize_memory_usage" in capsys.readouterr().err
