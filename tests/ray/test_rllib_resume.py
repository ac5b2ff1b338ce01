"""Issue 15 with ``--backend rllib``: a training driver killed with SIGKILL after a
checkpoint continues from it with ``python -m train --resume RUN_DIR`` (weights,
iteration and step counters restored; not bit for bit)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

from helpers_rllib import tiny_config  # noqa: E402

from train.cli import main as train_main  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

#: the tiny run of helpers_rllib with one env runner, for three iterations
#: of 120 agent steps, a checkpoint after each.
TINY = tiny_config("tiny_rllib_resume", 360, 1, "\n[checkpoint]\nevery = 120\n")


def _manifest(run: Path) -> dict | None:
    try:
        return json.loads((run / "checkpoints" / "latest.json").read_text())
    except (OSError, ValueError):
        return None


def _weights(path: Path) -> dict:
    from uav_subsume_env.envs.rllib import make_parallel_env
    from uav_subsume_env.evaluation import load_policy

    env = make_parallel_env(
        {
            "scenario": "trap",
            "overrides": {
                "layers": ("waypoint", "residual", "collision", "ground", "wind")
            },
        }
    )
    return load_policy(f"rllib:{path}", env).module.state_dict()


def test_killed_rllib_run_continues_from_its_checkpoint(ray_local, tmp_path, capsys):
    import torch

    conf = tmp_path / "tiny.toml"
    conf.write_text(TINY)
    run = tmp_path / "run"
    addr = ray_local.get_runtime_context().gcs_address
    argv = ["--backend", "rllib", "--config", str(conf), "--run-dir", str(run)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "train", *argv, "--ray-address", addr, "-v", "0"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while _manifest(run) is None:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() - t0 < 600, "no checkpoint in time"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    man = _manifest(run)
    if man["checkpoint"] == "checkpoint":  # pragma: no cover - finished first
        pytest.skip("the run finished before the kill")
    assert not (run / "result.json").exists()
    ckpt, steps, it = run / man["checkpoint"], man["agent_steps"], man["iteration"]
    assert steps >= 120 and it >= 1

    # the restored algorithm holds the checkpoint's weights: resumed for no more
    # iterations (a copy), its final checkpoint equals the one it resumed from
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    assert train_main(["--resume", str(copy), "--max-iterations", str(it)]) == 0
    a, b = _weights(ckpt), _weights(copy / "checkpoint")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    capsys.readouterr()

    assert train_main(["--resume", str(run), "-v", "0"]) == 0
    result = json.loads((run / "result.json").read_text())
    assert result["resumed_at"] == steps and result["timesteps"] >= 360
    rows = [json.loads(s) for s in (run / "progress.jsonl").read_text().splitlines()]
    # the iteration and step counters go on from the checkpoint's, not from 0
    assert [r["iteration"] for r in rows] == list(range(1, len(rows) + 1))
    assert rows[it]["agent_steps"] > steps == rows[it - 1]["agent_steps"]
    assert all(x["agent_steps"] < y["agent_steps"] for x, y in zip(rows, rows[1:]))
    assert result["iterations"] == len(rows) > it
    assert _manifest(run)["checkpoint"] == "checkpoint"
    assert not [p for p in run.rglob("*") if p.name.endswith((".tmp", ".old"))]

    # resuming the finished run is a no-op that says so
    capsys.readouterr()
    assert train_main(["--resume", str(run)]) == 0
    assert "is complete" in capsys.readouterr().err
