"""The tiny RLlib training config of the tests in this folder (one trap env, a
16 x 16 network, 120 agent steps per iteration)."""

from __future__ import annotations


def tiny_config(name: str, total_timesteps: int, env_runners: int, tail: str) -> str:
    """The config's TOML text; ``tail``: more tables (``[eval]``, ``[checkpoint]``)."""
    return f"""
name = "{name}"
algo = "ppo"
seed = 3
total_timesteps = {total_timesteps}
device = "cpu"
torch_threads = 1

[env]
scenario = "trap"
n_envs = 1
layers = ["waypoint", "residual", "collision", "ground", "wind"]

[env.overrides]
time_limit = 3.0

[algo_kwargs]
train_batch_size_per_learner = 120
minibatch_size = 60
num_epochs = 1
lr = 1e-3

[algo_kwargs.env_runners]
num_env_runners = {env_runners}
rollout_fragment_length = "auto"

[algo_kwargs.model_config]
fcnet_hiddens = [16, 16]
{tail}"""
