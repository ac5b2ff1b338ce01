"""TorchRL and BenchMARL (the ``[marl]`` extra): the TorchRL env and TorchRL's own
spec check, the BenchMARL task, one iteration of MAPPO, IPPO and MASAC through
``python -m train --backend benchmarl``, the ``benchmarl:`` policy and bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torchrl", reason="torchrl is not installed (the [marl] extra)")
pytest.importorskip("benchmarl", reason="benchmarl is not installed (the [marl] extra)")

import torch  # noqa: E402
from torchrl.envs.utils import (  # noqa: E402
    ExplorationType,
    check_env_specs,
    set_exploration_type,
    step_mdp,
)

import uav_subsume_env  # noqa: E402
from train.benchmarl import (  # noqa: E402
    BENCHMARL_ALGOS,
    algorithm_config,
    benchmarl_config_from_dict,
    experiment_config,
    load_benchmarl_config,
)
from train.cli import main as train_main  # noqa: E402
from uav_subsume_env.envs.benchmarl import (  # noqa: E402
    PAPER_TEAM_CONFIG,
    UavSubsumeTask,
    benchmarl_task,
)
from uav_subsume_env.envs.torchrl import (  # noqa: E402
    TorchRLParallelAdapter,
    import_torchrl,
    make_torchrl_env,
)
from uav_subsume_env.evaluation import load_policy  # noqa: E402
from uav_subsume_env.evaluation.benchmarl_policy import (  # noqa: E402
    BenchMARLPolicy,
    find_checkpoint,
)

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["waypoint", "residual", "collision", "uav", "ground", "wind"]
AGENTS = [f"uav_{i}" for i in range(7)]

TINY = """
name = "tiny_benchmarl"
algorithm = "mappo"
seed = 3
frames = 40                 # = the collected batch: one iteration
device = "cpu"

[env]
scenario = "paper"
n_envs = 2
layers = ["waypoint", "residual", "collision", "uav", "ground", "wind"]

[env.overrides]
time_limit = 2.0            # 20 agent steps: two episodes per env in a batch

[experiment]
on_policy_collected_frames_per_batch = 40
on_policy_minibatch_size = 20
on_policy_n_minibatch_iters = 1
off_policy_collected_frames_per_batch = 40
off_policy_train_batch_size = 20
off_policy_n_optimizer_steps = 2
off_policy_memory_size = 200

[model]
num_cells = [16]

[eval]
final_episodes = 1
"""


def _one_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------- TorchRL env


def test_torchrl_env_passes_torchrls_spec_check():
    env = make_torchrl_env("paper", seed=0, time_limit=3.0)
    try:
        assert env.group_map == {"uav": AGENTS}
        assert env.batch_size == torch.Size([])
        obs = env.observation_spec["uav", "observation"]
        assert tuple(obs.shape) == (7, env.observation_space("uav_0").shape[0])
        assert tuple(env.full_action_spec["uav", "action"].shape) == (7, 3)
        assert "state" in env.observation_spec.keys()
        assert ("uav", "mask") in env.observation_spec.keys(True, True)
        check_env_specs(env, seed=0)
    finally:
        env.close()


def test_torchrl_rollout_matches_the_pettingzoo_env_while_uavs_leave():
    """Random surface commands crash the UAVs one by one: the TorchRL env gives the
    PettingZoo env's observations and rewards for the live UAVs, masks and zeros for
    the ones that left, and ends the episode when the last one has finished."""
    ov = {"action_mode": "surfaces", "time_limit": 12.0}
    env = make_torchrl_env("paper", seed=4, return_state=False, **ov)
    ref = uav_subsume_env.parallel_env("paper", **ov)
    ref.reset(seed=4)  # the wrapper's own reset, at construction
    ref_obs, _ = ref.reset()  # later resets continue the seed's sequence
    rng = np.random.default_rng(0)
    td = env.reset()
    np.testing.assert_array_equal(
        td["uav", "observation"].numpy(), np.stack([ref_obs[a] for a in AGENTS])
    )
    left_at: dict[str, int] = {}
    steps = 0
    while True:
        acts = rng.uniform(-1, 1, size=(7, 4)).astype(np.float32)
        td["uav", "action"] = torch.as_tensor(acts)
        td = env.step(td)
        live = list(ref.agents)
        obs, rew, terms, truncs, _ = ref.step({a: acts[AGENTS.index(a)] for a in live})
        steps += 1
        nxt = td["next"]
        for i, a in enumerate(AGENTS):
            if a in live:
                assert nxt["uav", "observation"][i].numpy() == pytest.approx(obs[a])
                assert float(nxt["uav", "reward"][i, 0]) == pytest.approx(rew[a])
                assert bool(nxt["uav", "terminated"][i, 0]) == terms[a]
                assert bool(nxt["uav", "done"][i, 0]) == (terms[a] or truncs[a])
                assert bool(nxt["uav", "mask"][i]) == (a in ref.agents)
                if terms[a] or truncs[a]:
                    left_at[a] = steps
            else:  # left earlier: masked, zero, done
                assert not bool(nxt["uav", "mask"][i])
                assert float(nxt["uav", "reward"][i, 0]) == 0.0
                assert not nxt["uav", "observation"][i].any()
                assert bool(nxt["uav", "done"][i, 0])
        assert bool(nxt["done"]) == (not ref.agents)
        if not ref.agents:
            break
        td = step_mdp(td)
    assert sorted(left_at) == AGENTS
    assert len(set(left_at.values())) > 1  # they left at different steps
    assert steps == max(left_at.values()) <= 120
    env.close()


def test_adapter_drops_actions_of_finished_uavs_and_flattens_infos():
    env = TorchRLParallelAdapter(
        uav_subsume_env.parallel_env("paper", action_mode="surfaces", time_limit=12.0)
    )
    _, infos = env.reset(seed=4)
    assert infos["uav_0"] == {"arrived": 0.0, "crashed": 0.0}
    rng = np.random.default_rng(0)
    crashed = 0.0
    while env.agents:
        acts = {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in AGENTS}
        _, _, _, _, infos = env.step(acts)  # finished UAVs' actions are dropped
        assert all(set(i) == {"arrived", "crashed"} for i in infos.values())
        crashed += sum(i["crashed"] for i in infos.values())
    assert crashed >= 1.0
    assert env.max_cycles == 120 and tuple(env.unwrapped.possible_agents) == tuple(
        AGENTS
    )


def test_missing_torchrl_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "torchrl", None)
    with pytest.raises(ImportError, match=r"\[marl\] extra") as e:
        import_torchrl()
    assert "\n" not in str(e.value)
    with pytest.raises(ImportError, match=r"\[marl\] extra"):
        make_torchrl_env("paper")


# --------------------------------------------------------------------- BenchMARL task


def test_benchmarl_task_specs_and_seeds():
    task = UavSubsumeTask.PAPER_TEAM.get_task()
    assert task.config == PAPER_TEAM_CONFIG and task.name == "PAPER_TEAM"
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    jitter = [20.0, 5.0, 0.05]
    ov = {"time_limit": 2.0, "layers": LAYERS, "start_jitter": jitter}
    task = benchmarl_task("paper", ov)
    make = task.get_env_fun(num_envs=2, continuous_actions=True, seed=7, device="cpu")
    a, b = make(), make()
    try:
        assert task.group_map(a) == {"uav": AGENTS}
        assert list(task.observation_spec(a)["uav"].keys()) == ["observation"]
        assert list(task.info_spec(a)["uav"].keys()) == ["info"]
        assert list(task.state_spec(a).keys()) == ["state"]
        assert task.action_mask_spec(a) is None and task.max_steps(a) == 20
        # env k of one maker is seeded seed + k: different first episodes
        ra, rb = a.reset(), b.reset()
        assert not torch.equal(ra["uav", "observation"], rb["uav", "observation"])
        c = make_torchrl_env(
            "paper",
            seed=8,
            time_limit=2.0,
            layers=tuple(LAYERS),
            start_jitter=tuple(jitter),
        )
        assert torch.equal(c.reset()["uav", "observation"], rb["uav", "observation"])
        c.close()
    finally:
        a.close()
        b.close()
    with pytest.raises(ValueError, match="unknown key"):
        benchmarl_task("paper").__class__("X", {"scenario": "paper", "typo": 1})
    with pytest.raises(ValueError, match="continuous actions only"):
        task.get_env_fun(1, continuous_actions=False, seed=0, device="cpu")


@pytest.mark.parametrize("algorithm", BENCHMARL_ALGOS)
def test_shipped_config_validates(algorithm, tmp_path):
    cfg = load_benchmarl_config(ROOT / "train/configs/paper_team_benchmarl.toml")
    cfg = benchmarl_config_from_dict({**cfg.to_dict(), "algorithm": algorithm})
    ec = experiment_config(cfg, tmp_path, "cpu")  # BenchMARL's own validate()
    ac = algorithm_config(cfg)
    assert type(ac).__name__.lower() == f"{algorithm}config"
    assert ec.max_n_frames == cfg.frames and ec.checkpoint_at_end
    assert ec.exclude_buffer_from_checkpoint and ec.loggers == ["csv"]
    assert cfg.env.layers == tuple(LAYERS) and cfg.env.scenario == "paper"


# --------------------------------------------------------------------- training


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def _obs_batch(seed: int = 11) -> dict[str, np.ndarray]:
    env = uav_subsume_env.parallel_env("paper", time_limit=2.0, layers=tuple(LAYERS))
    obs, _ = env.reset(seed=seed)
    return obs


@pytest.mark.parametrize("algorithm", BENCHMARL_ALGOS)
def test_one_iteration_trains_writes_and_evaluates(algorithm, tiny, tmp_path, capsys):
    from benchmarl.experiment import Experiment

    run = tmp_path / "run"
    rc = train_main(
        [
            "--backend",
            "benchmarl",
            "--algorithm",
            algorithm,
            "--config",
            str(tiny),
            "--run-dir",
            str(run),
            "--no-progress",
            "-v",
            "0",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    # torch_threads = 1 holds although TorchRL's SerialEnv.close raises the count
    assert torch.get_num_threads() == 1
    result = json.loads((run / "result.json").read_text())
    assert result["algorithm"] == algorithm and result["iterations"] == 1
    assert result["frames"] == 40 and 0 < result["timesteps"] <= 40 * 7
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["frames"] == 40
    assert rows[0]["episodes"] >= 2  # 20-step episodes in 20-step env slices
    manifest = json.loads((run / "model.json").read_text())
    assert manifest["algo"] == algorithm and manifest["layers"] == LAYERS
    assert manifest["scenario"] == "paper" and manifest["agents"] == AGENTS
    ckpt, exp_dir, _ = find_checkpoint(run)
    assert ckpt == run / manifest["checkpoint"] and ckpt.name == "checkpoint_40.pt"
    assert (exp_dir / "config.pkl").is_file()
    assert json.loads((run / "config.json").read_text())["backend"] == "benchmarl"
    # the final evaluation flew the trained policy through the benchmarl: loader
    summary = json.loads((run / "eval" / "final" / "summary.json").read_text())
    assert summary["config"]["policy"] == f"benchmarl:{run.resolve()}"
    assert len(summary["episodes"]) == 1
    assert result["final_eval"]["uav_arrival"]["n"] == 7

    # the policy as BenchMARL itself restores it acts as the benchmarl: policy does
    env = uav_subsume_env.parallel_env("paper", time_limit=2.0, layers=tuple(LAYERS))
    pol = load_policy(f"benchmarl:{run}", env)
    assert isinstance(pol, BenchMARLPolicy) and pol.frames == 40
    obs = _obs_batch()
    ours = pol.act(obs)
    exp = Experiment.reload_from_file(str(ckpt), {"save_folder": str(tmp_path)})
    try:
        actor = exp.algorithm.get_policy_for_loss("uav")
        from tensordict import TensorDict

        td = TensorDict(
            {
                "uav": TensorDict(
                    {"observation": torch.as_tensor(np.stack(list(obs.values())))},
                    batch_size=[7],
                )
            },
            batch_size=[],
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            ref = actor(td)["uav", "action"].numpy()
    finally:
        exp.close()
    np.testing.assert_allclose(np.stack(list(ours.values())), ref, atol=1e-5)
    assert np.abs(ref).max() > 0  # not the zero residual
    # the same policy from the experiment folder and from the checkpoint file
    for spec in (exp_dir, ckpt):
        again = BenchMARLPolicy(env, spec).act(obs)
        np.testing.assert_allclose(again["uav_3"], ours["uav_3"], atol=1e-6)
    # live UAVs keep their slot; shared parameters: any number of rows
    some = {a: obs[a] for a in ("uav_2", "uav_5")}
    np.testing.assert_allclose(pol.act(some)["uav_5"], ours["uav_5"], atol=1e-6)
    rows10 = np.concatenate([np.stack(list(obs.values()))] * 2)[:10]
    out10 = pol.act_array(rows10)
    assert out10.shape == (10, 3)
    np.testing.assert_allclose(out10[7:], out10[:3], atol=1e-6)
    assert np.all(np.abs(out10) <= 1.0)


# --------------------------------------------------------------------- bad input


def test_bad_cli_input_is_one_line(tiny, tmp_path, capsys):
    base = ["--config", str(tiny), "--run-dir", str(tmp_path / "r"), "-v", "0"]
    assert train_main(["--backend", "benchmarl", "--algorithm", "qmix", *base]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "unknown algorithm 'qmix'" in line and "mappo, ippo, masac" in line
    assert train_main(["--algorithm", "mappo", *base]) == 2
    assert "need --backend benchmarl" in _one_line(capsys.readouterr().err)
    assert train_main(["--backend", "benchmarl", "--total-timesteps", "9", *base]) == 2
    assert "not used by --backend benchmarl" in _one_line(capsys.readouterr().err)
    for key, match in (
        ("experiment.no_such_field=1", "no_such_field"),
        ("mappo.lambda_=0.9", "lambda_"),
        ("experiment.checkpoint_interval=30", "not a multiple"),
        ('experiment.save_folder="/x"', "set by this command"),
        ("typo=1", "unknown key"),
        ('model.activation="swish"', "activation"),
    ):
        assert train_main(["--backend", "benchmarl", "--set", key, *base]) == 2
        assert match in _one_line(capsys.readouterr().err), key
    assert not (tmp_path / "r").exists()  # nothing written for a bad config


def test_bad_policy_paths_are_one_line(tmp_path):
    env = uav_subsume_env.parallel_env("paper", time_limit=2.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / "config.pkl").write_bytes(b"")
    sb3 = tmp_path / "sb3"
    sb3.mkdir()
    (sb3 / "model.json").write_text(json.dumps({"algo": "ppo"}))
    gone = tmp_path / "gone"
    gone.mkdir()
    (gone / "model.json").write_text(
        json.dumps({"format": "uav_subsume_env.benchmarl/1", "checkpoint": "x.pt"})
    )
    stray = tmp_path / "weights.pt"
    stray.write_bytes(b"")
    for spec, match in (
        ("benchmarl", "needs a run"),
        (f"benchmarl:{tmp_path / 'nope'}", "nothing at"),
        (f"benchmarl:{empty}", "no checkpoint in"),
        (f"benchmarl:{exp}", "no checkpoint in"),
        (f"benchmarl:{sb3}", "not a BenchMARL run's manifest"),
        (f"benchmarl:{gone}", "is missing"),
        (f"benchmarl:{stray}", "not a checkpoint_<frames>.pt"),
    ):
        with pytest.raises(ValueError, match=match) as e:
            load_policy(spec, env)
        assert "\n" not in str(e.value), spec


def test_policy_without_benchmarl_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "benchmarl.algorithms", None)
    env = uav_subsume_env.parallel_env("paper", time_limit=2.0)
    with pytest.raises(ValueError, match=r"\[marl\] extra") as e:
        load_policy(f"benchmarl:{tmp_path}", env)
    assert "\n" not in str(e.value)
