"""RLlib: the env wrapper, one PPO iteration end to end, the ``rllib:`` policy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

from helpers_rllib import tiny_config  # noqa: E402

from train.cli import main as train_main  # noqa: E402
from train.config import config_from_dict  # noqa: E402
from train.rllib import build_algorithm_config  # noqa: E402
from uav_subsume_env.envs.rllib import (  # noqa: E402
    env_config,
    make_parallel_env,
    make_rllib_env,
    rllib_env_class,
)
from uav_subsume_env.evaluation import evaluate, load_policy  # noqa: E402

LAYERS = ["waypoint", "residual", "collision", "ground", "wind"]
DEFAULT_RESIDUAL = ["waypoint", "residual", "collision", "uav", "ground", "wind"]

#: one iteration, two env runners, a one-episode final evaluation
TINY = tiny_config("tiny_rllib", 1, 2, "\n[eval]\nfinal_episodes = 1\nworkers = 1\n")


class _StubParallel:
    """Two agents; at step 2 'a' terminates while 'b' is truncated."""

    possible_agents = ["a", "b"]

    def __init__(self) -> None:
        import gymnasium

        self._space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.agents: list[str] = []
        self.k = 0

    def observation_space(self, agent):
        return self._space

    def action_space(self, agent):
        return self._space

    def reset(self, seed=None, options=None):
        self.agents, self.k = list(self.possible_agents), 0
        return {a: np.zeros(2, np.float32) for a in self.agents}, {}

    def step(self, actions):
        self.k += 1
        last = self.k == 2
        obs = {a: np.zeros(2, np.float32) for a in self.agents}  # live at start
        terms = {a: last and a == "a" for a in self.agents}
        truncs = {a: last and a == "b" for a in self.agents}
        rew = dict.fromkeys(self.agents, 0.0)
        infos = {a: {} for a in self.agents}
        if last:
            self.agents = []
        return obs, rew, terms, truncs, infos


def test_wrapper_ends_episode_on_mixed_termination_and_truncation():
    env = rllib_env_class()(_StubParallel())
    env.reset(seed=0)
    _, _, terms, truncs, _ = env.step({"a": np.zeros(2), "b": np.zeros(2)})
    assert not terms["__all__"] and not truncs["__all__"]
    _, _, terms, truncs, _ = env.step({"a": np.zeros(2), "b": np.zeros(2)})
    # RLlib's own rule (every agent truncated) would say False to both
    assert terms["__all__"] is False and truncs["__all__"] is True


def test_rllib_env_builds_from_plain_kwargs_and_runs_to_the_end():
    cfg = env_config("trap", {"time_limit": 1.0, "layers": tuple(LAYERS)})
    assert json.loads(json.dumps(cfg)) == cfg  # plain data for every worker
    env = make_rllib_env(cfg)
    assert env.par_env.layers == tuple(LAYERS)
    obs, _ = env.reset(seed=5)
    ref = make_parallel_env(cfg)
    ref_obs, _ = ref.reset(seed=5)
    np.testing.assert_array_equal(obs["uav_0"], ref_obs["uav_0"])
    steps = 0
    while True:
        acts = {a: np.zeros(3, np.float32) for a in obs}
        obs, _, terms, truncs, _ = env.step(acts)
        steps += 1
        if terms["__all__"] or truncs["__all__"]:
            break
    assert steps == 10 and truncs["__all__"] and not env.par_env.agents
    with pytest.raises(ValueError, match="unknown key"):
        make_parallel_env({"scenario": "trap", "time_limit": 3.0})


def test_rllib_episodes_with_uavs_leaving_at_different_steps():
    """RLlib's own env runner (in this process) over 7 UAVs that crash one by one
    (random surface commands): every agent leaves at its own step and the episode
    ends when the last one does."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    from uav_subsume_env.envs.rllib import (
        RLLIB_ENV_NAME,
        SHARED_POLICY_ID,
        register_rllib_env,
        shared_policy_mapping,
    )

    register_rllib_env()
    ov = {"action_mode": "surfaces", "time_limit": 12.0}
    conf = (
        PPOConfig()
        .environment(RLLIB_ENV_NAME, env_config=env_config("paper", ov))
        .multi_agent(
            policies={SHARED_POLICY_ID}, policy_mapping_fn=shared_policy_mapping
        )
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)
        .debugging(seed=0)
    )
    runner = MultiAgentEnvRunner(config=conf)
    try:
        (ep,) = runner.sample(num_episodes=1, random_actions=True)
    finally:
        runner.stop()
    lens = {a: len(sa) for a, sa in ep.agent_episodes.items()}
    assert ep.is_done and len(lens) == 7
    assert len(set(lens.values())) > 1  # UAVs left at different steps
    assert max(lens.values()) == ep.env_t <= 120
    assert ep.agent_steps() == sum(lens.values())


@pytest.mark.parametrize("name", ["trap_escape_rllib", "paper_team_rllib"])
def test_shipped_rllib_configs_build(name):
    from train.config import load_config

    path = Path(__file__).parents[2] / "train" / "configs" / f"{name}.toml"
    conf = build_algorithm_config(load_config(path))
    conf.validate()  # RLlib's own consistency checks (batch sizes, spaces, ...)
    # the shipped configs train on the default layers (with the "uav" layer)
    assert conf.env_config["overrides"]["layers"] == DEFAULT_RESIDUAL
    assert conf.num_env_runners == 2 and conf.policies.keys() == {"shared_policy"}
    assert conf.sample_timeout_s is None  # slow runners' samples are not dropped


def test_rllib_config_errors():
    with pytest.raises(ValueError, match="rllib backend trains ppo"):
        build_algorithm_config(config_from_dict({"algo": "sac", "env": {}}))
    with pytest.raises(ValueError, match="respawn"):
        build_algorithm_config(config_from_dict({"env": {"respawn": True}}))
    bad = config_from_dict({"env": {}, "algo_kwargs": {"no_such_arg": 1}})
    with pytest.raises(ValueError, match="no_such_arg"):
        build_algorithm_config(bad)


def test_one_iteration_checkpoint_policy_and_harness(ray_local, tmp_path, capsys):
    conf = tmp_path / "tiny.toml"
    conf.write_text(TINY)
    run = tmp_path / "run"
    rc = train_main(
        ["--backend", "rllib", "--config", str(conf), "--run-dir", str(run), "-v", "0"]
    )
    assert rc == 0
    result = json.loads((run / "result.json").read_text())
    assert result["iterations"] == 1 and result["timesteps"] >= 120
    assert result["env_runners"] == 2
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["agent_steps"] == result["timesteps"]
    side = json.loads((run / "checkpoint" / "uav_policy.json").read_text())
    assert side["layers"] == LAYERS and side["module_id"] == "shared_policy"
    assert result["final_eval"]["success"]["n"] == 1
    assert (run / "eval" / "final" / "summary.json").is_file()

    # the checkpoint as an evaluation policy: deterministic = the Gaussian's mean
    env = make_parallel_env({"scenario": "trap", "overrides": {"layers": LAYERS}})
    pol = load_policy(f"rllib:{run}", env)
    obs, _ = env.reset(seed=0)
    import torch

    x = torch.as_tensor(np.stack([obs["uav_0"]] * 2))
    with torch.no_grad():
        logits = pol.module.forward_inference({"obs": x})["action_dist_inputs"]
    mean = np.clip(logits[:, :3].numpy().astype(np.float64), -1.0, 1.0)
    acts = pol.act(obs)
    np.testing.assert_allclose(acts["uav_0"], mean[0], rtol=0, atol=1e-6)
    assert pol.act(obs)["uav_0"].tolist() == acts["uav_0"].tolist()  # deterministic

    # one episode through the harness (same result whichever spec form is used)
    a = evaluate(
        "trap",
        f"rllib:{run}",
        episodes=1,
        seed=7,
        workers=1,
        overrides={"layers": tuple(LAYERS), "time_limit": 3.0},
        progress=False,
    )
    b = evaluate(
        "trap",
        f"rllib:{run / 'checkpoint'}",
        episodes=1,
        seed=7,
        workers=1,
        overrides={"layers": tuple(LAYERS), "time_limit": 3.0},
        progress=False,
    )
    assert a.episodes[0].seed == 7
    assert json.dumps(a.summary, sort_keys=True) == json.dumps(
        b.summary, sort_keys=True
    )


def test_rllib_policy_bad_paths(tmp_path):
    env = make_parallel_env({"scenario": "trap", "overrides": {}})
    with pytest.raises(ValueError, match="no checkpoint folder"):
        load_policy(f"rllib:{tmp_path / 'missing'}", env)
    with pytest.raises(ValueError, match="not an RLlib checkpoint"):
        load_policy(f"rllib:{tmp_path}", env)
    with pytest.raises(ValueError, match="needs a checkpoint"):
        load_policy("rllib", env)


def test_train_cli_rejects_rllib_flags_without_backend(tmp_path, capsys):
    rc = train_main(["--num-env-runners", "2", "--run-dir", str(tmp_path / "r")])
    assert rc == 2
    assert "need --backend rllib" in capsys.readouterr().err
