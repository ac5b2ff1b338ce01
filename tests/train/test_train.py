"""End to end: a short PPO run trains, checkpoints, evaluates with the harness,
saves; the evaluation side loads the model as ``sb3:PATH`` and flies it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # train/ runs from a checkout

from train.cli import add_arguments, run  # noqa: E402
from train.config import apply_overrides, load_config  # noqa: E402

CONFIG = ROOT / "train" / "configs" / "trap_escape_ppo.toml"
SHORT = [
    "env.overrides.time_limit=3.0",
    "algo_kwargs.n_steps=64",
    "algo_kwargs.batch_size=128",
    "algo_kwargs.n_epochs=2",
    "eval.workers=1",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import argparse

    run_dir = tmp_path_factory.mktemp("run")
    args = add_arguments(argparse.ArgumentParser()).parse_args(
        [
            "--config",
            str(CONFIG),
            "--total-timesteps",
            "2048",
            "--n-envs",
            "16",
            "--eval-every",
            "1024",
            "--eval-episodes",
            "1",
            "--final-eval-episodes",
            "1",
            "--checkpoint-every",
            "1024",
            "--run-dir",
            str(run_dir),
            "--no-progress",
            "--verbose",
            "0",
            *[x for s in SHORT for x in ("--set", s)],
        ]
    )
    assert run(args) == 0
    return run_dir


def test_run_folder(trained):
    r = json.loads((trained / "result.json").read_text())
    assert r["timesteps"] == 2048 and r["device"] in ("cpu", "cuda")
    assert (trained / "model.zip").is_file()
    meta = json.loads((trained / "model.json").read_text())
    assert meta["algo"] == "ppo" and meta["scenario"] == "trap"
    assert meta["layers"] == [
        "waypoint",
        "residual",
        "collision",
        "uav",
        "ground",
        "wind",
    ]
    assert list((trained / "checkpoints").glob("ppo_*_steps.zip"))
    assert (trained / "best_model.zip").is_file()
    assert len(r["eval_history"]) == 2 and r["episodes"] > 0
    assert "uav_arrival" in r["final_eval"]
    assert list((trained / "tb").rglob("events.out.tfevents.*"))
    cfg = json.loads((trained / "config.json").read_text())
    assert cfg["env"]["n_envs"] == 16


def test_evaluation_loads_model(trained):
    import uav_subsume_env
    from uav_subsume_env.evaluation import evaluate, load_policy
    from uav_subsume_env.evaluation.learned import SB3Policy

    env = uav_subsume_env.parallel_env("trap", time_limit=1.0)
    pol = load_policy(f"sb3:{trained / 'model.zip'}", env)
    assert isinstance(pol, SB3Policy)
    obs, _ = env.reset(seed=0)
    act = pol.act(obs)
    assert set(act) == set(obs) and act["uav_0"].shape == (3,)
    assert np.all(np.abs(act["uav_0"]) <= 1.0)
    res = evaluate(
        "trap",
        policy=f"sb3:ppo:{trained / 'model.zip'}",
        episodes=1,
        workers=1,
        overrides={"time_limit": 1.0},
        progress=False,
    )
    assert res.summary["episodes"] == 1
    # a model does not load into an env with other observations
    with pytest.raises(ValueError, match="observations have shape"):
        load_policy(
            f"sb3:{trained / 'model.zip'}", uav_subsume_env.parallel_env("paper")
        )


def test_config_errors():
    cfg = load_config(CONFIG)
    assert cfg.algo == "ppo" and cfg.env.scenario == "trap"
    with pytest.raises(ValueError, match="unknown key"):
        apply_overrides(cfg, ["env.bogus=1"])
    with pytest.raises(ValueError, match="algo"):
        apply_overrides(cfg, ["algo=dqn"])
    assert apply_overrides(cfg, ["algo_kwargs.n_steps=8"]).algo_kwargs["n_steps"] == 8


@pytest.mark.slow
def test_sac_short_run(tmp_path):
    import argparse

    args = add_arguments(argparse.ArgumentParser()).parse_args(
        [
            "--config",
            str(ROOT / "train" / "configs" / "trap_escape_sac.toml"),
            "--total-timesteps",
            "1024",
            "--n-envs",
            "4",
            "--eval-every",
            "0",
            "--final-eval-episodes",
            "0",
            "--run-dir",
            str(tmp_path),
            "--no-progress",
            "--set",
            "algo_kwargs.learning_starts=256",
            "--set",
            "env.overrides.time_limit=3.0",
        ]
    )
    assert run(args) == 0
    assert (tmp_path / "model.zip").is_file()


@pytest.mark.slow
def test_training_is_deterministic():
    """SB3's test_deterministic, ours: two runs with one seed give the same weights."""
    import torch
    from stable_baselines3 import PPO

    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    params = []
    for _ in range(2):
        venv = UavSubsumeVecEnv("trap", n_envs=2, seed=0, time_limit=2.0)
        model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=2, seed=3)
        model.learn(64)
        params.append(torch.cat([p.flatten() for p in model.policy.parameters()]))
    assert torch.equal(params[0], params[1])


def test_trains_a_residual_beside_a_registered_layer(tmp_path, capsys):
    """``--import`` registers a user layer that ``env.layers`` names; a module that
    does not import is a one-line error."""
    import argparse

    base = [
        "--config", str(CONFIG), "--total-timesteps", "256", "--n-envs", "2",
        "--eval-every", "0", "--final-eval-episodes", "0", "--no-progress",
        "--verbose", "0", "--set", "algo_kwargs.n_steps=64",
        "--set", "algo_kwargs.batch_size=64", "--set", "env.overrides.time_limit=3.0",
    ]  # fmt: skip
    layers = '["waypoint","residual","idle_layer","collision","uav","ground","wind"]'
    p = add_arguments(argparse.ArgumentParser())
    args = p.parse_args(
        [*base, "--run-dir", str(tmp_path / "bad"), "--import", "no_such_module_x"]
    )
    assert run(args) == 2
    assert "no_such_module_x" in capsys.readouterr().err
    sys.path.insert(0, str(ROOT / "tests" / "train"))
    args = p.parse_args(
        [*base, "--run-dir", str(tmp_path / "ok"), "--import", "train_layer_defs",
         "--set", f"env.layers={layers}"]
    )  # fmt: skip
    assert run(args) == 0
    side = json.loads((tmp_path / "ok" / "model.json").read_text())
    assert "idle_layer" in json.dumps(side)
