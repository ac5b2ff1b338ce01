"""Evaluation sweeps as Ray tasks equal the local harness, bit for bit."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("ray")

from uav_subsume_env.cli import main  # noqa: E402
from uav_subsume_env.evaluation import evaluate  # noqa: E402
from uav_subsume_env.evaluation.ray_backend import (  # noqa: E402
    evaluate_ray,
    init_ray,
    sweep_ray,
)

SHORT = {"time_limit": 4.0}


def _dump(res) -> str:
    """The metrics as exact JSON (floats by repr, NaN kept)."""
    return json.dumps(
        {"episodes": [m.to_dict() for m in res.episodes], "summary": res.summary},
        sort_keys=True,
    )


def test_ray_sweep_equals_local_harness(ray_local, tmp_path):
    seeds = dict(episodes=3, seed=3)
    local = evaluate(
        "trap", "baseline", workers=1, overrides=SHORT, progress=False, **seeds
    )
    remote = evaluate_ray("trap", "baseline", overrides=SHORT, progress=True, **seeds)
    assert remote.config["backend"] == "ray"
    assert "backend" not in local.config
    assert [m.seed for m in remote.episodes] == [3, 4, 5]
    assert _dump(remote) == _dump(local)
    # same chunking as a local run with the same worker count
    assert remote.config["chunk_size"] == 2 and remote.config["workers"] == 2
    lp, rp = local.write(tmp_path / "local"), remote.write(tmp_path / "ray")
    for key in ("episode_csv", "uav_csv"):
        assert rp[key].read_bytes() == lp[key].read_bytes()


def test_ray_sweep_scenarios_x_policies(ray_local):
    """scenarios x policies x seeds at once; a non-baseline policy equals local."""
    out = sweep_ray(
        ["trap", "paper_single"],
        ["baseline", "random_residual:0.5"],
        episodes=1,
        seed=10,
        overrides={"time_limit": 3.0},
    )
    assert list(out) == [
        ("trap", "baseline"),
        ("trap", "random_residual:0.5"),
        ("paper_single", "baseline"),
        ("paper_single", "random_residual:0.5"),
    ]
    local = evaluate(
        "paper_single",
        "random_residual:0.5",
        episodes=1,
        seed=10,
        workers=1,
        overrides={"time_limit": 3.0},
        progress=False,
    )
    assert _dump(out[("paper_single", "random_residual:0.5")]) == _dump(local)
    assert out[("trap", "baseline")].config["scenario"] == "trap"


def test_existing_cluster_by_address(ray_local, tmp_path):
    """Another driver joins the session's Ray by its (loopback) address; this
    process, already connected, reuses its connection and does not shut it down."""
    import subprocess
    import sys

    addr = ray_local.get_runtime_context().gcs_address
    assert init_ray() is False  # already connected: nothing started
    res = evaluate_ray(
        "trap", "baseline", episodes=1, address=addr, overrides=SHORT, progress=False
    )
    assert ray_local.is_initialized() and res.episodes[0].seed == 0
    out = tmp_path / "joined"
    cmd = [
        sys.executable,
        "-m",
        "uav_subsume_env.cli",
        "evaluate",
        "--backend",
        "ray",
        "--ray-address",
        addr,
        "--scenario",
        "trap",
        "--episodes",
        "1",
        "--time-limit",
        "4",
        "--quiet",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads((out / "summary.json").read_text())
    paths = res.write(tmp_path / "here")
    here = json.loads(paths["json"].read_text())
    # how it ran (run.json) says ray; what was computed (summary.json) is the same
    run = json.loads((out / "run.json").read_text())
    assert run["backend"] == json.loads(paths["run"].read_text())["backend"] == "ray"
    assert doc["episodes"] == here["episodes"]


def test_cli_backend_ray(ray_local, tmp_path):
    """``uav-subsume evaluate --backend ray`` writes what a local run writes."""
    args = [
        "evaluate",
        "--scenario",
        "trap",
        "--episodes",
        "2",
        "--seed",
        "1",
        "--time-limit",
        "6",
        "--quiet",
    ]
    assert main([*args, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    docs = {
        k: json.loads((tmp_path / k / "summary.json").read_text())
        for k in ("local", "ray")
    }
    assert json.loads((tmp_path / "ray" / "run.json").read_text())["backend"] == "ray"
    assert "backend" not in docs["ray"]["config"]
    assert docs["ray"]["config"] == docs["local"]["config"]  # the same question
    for key in ("aggregate", "episodes"):
        assert docs["ray"][key] == docs["local"][key]
    for name in ("episodes.csv", "uavs.csv"):
        assert (tmp_path / "ray" / name).read_bytes() == (
            tmp_path / "local" / name
        ).read_bytes()
    assert ray_local.is_initialized()  # the CLI joined the session's Ray


def test_cli_ray_flags_need_ray_backend(capsys):
    rc = main(["evaluate", "--ray-address", "auto", "--episodes", "1"])
    assert rc == 2
    assert "--backend ray" in capsys.readouterr().err


def test_backend_ray_without_ray_is_a_clear_error(monkeypatch, tmp_path, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # 'import ray' now fails
    rc = main(
        [
            "evaluate",
            "--backend",
            "ray",
            "--scenario",
            "trap",
            "--episodes",
            "1",
            "--quiet",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert rc == 2
    assert "needs Ray: pip install -e '.[ray]'" in capsys.readouterr().err
    from train.cli import main as train_main

    rc = train_main(
        ["--backend", "rllib", "--run-dir", str(tmp_path / "run"), "-v", "0"]
    )
    assert rc == 2
    assert "needs Ray" in capsys.readouterr().err


def test_ray_evaluation_killed_and_resumed(ray_local, tmp_path):
    """Issue 15 with ``--backend ray``: a driver killed with SIGKILL once a chunk is
    recorded; ``--resume`` through Ray ends with the files of an uninterrupted Ray
    run, byte for byte."""
    import subprocess
    import sys
    import time

    addr = ray_local.get_runtime_context().gcs_address
    args = [
        "evaluate",
        "--backend",
        "ray",
        "--ray-address",
        addr,
        "--scenario",
        "trap",
        "--episodes",
        "4",
        "--time-limit",
        "3",
        "--chunk-size",
        "1",
        "--quiet",
    ]
    ref, out = tmp_path / "ref", tmp_path / "killed"
    assert main([*args, "--out", str(ref)]) == 0
    proc = subprocess.Popen(
        [sys.executable, "-m", "uav_subsume_env.cli", *args, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while not list((out / ".partial").glob("chunk_*.pkl")):
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() - t0 < 600
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    assert main([*args, "--resume", "--out", str(out)]) == 0
    for name in ("summary.json", "uavs.csv", "episodes.csv"):
        assert (out / name).read_bytes() == (ref / name).read_bytes()
    assert not (out / ".partial").exists()
