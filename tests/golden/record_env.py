"""Record the env-level golden set from the numpy engine (run once, before the rewrite).

    PYTHONPATH=/path/to/numpy-engine-checkout python tests/golden/record_env.py

The PettingZoo ``paper`` env in each action mode, seed 3, 15 agent steps of random
actions drawn from a fixed generator (seed 11) inside each action space; observations,
rewards and terminations of every step go to tests/golden/env.npz.
"""

from pathlib import Path

import numpy as np

from uav_subsume_env import parallel_env

MODES = ("residual", "guidance", "surfaces")
STEPS = 15


#: The numpy engine's layers (the paper's; the default has "uav" since issue 13).
PAPER = ("waypoint", "collision", "ground", "wind")


def record(mode: str) -> dict[str, np.ndarray]:
    layers = PAPER[:1] + ("residual",) + PAPER[1:] if mode == "residual" else PAPER
    # issue 13's later options off too: buildings are turned around, never climbed
    go = {
        "building_climb": False,
        "detect_speed_scaled": False,
        "weigh_obstacles": False,
        "residual_detect_limit": False,
        "standoff_angle": 0.0,
        "climb_descent_aware": False,
        "governor": {"ff_guard": 0.0},
    }
    env = parallel_env(
        scenario="paper", action_mode=mode, layers=layers, guidance_overrides=go
    )
    # the roof column of onboard_obstacles (issue 13) is not in the golden set
    sl = env.engine.layout.slices["onboard_obstacles"]
    width = sl.stop - sl.start
    K = env.engine.sim.n_candidates
    drop = (
        np.arange(sl.start + 10, sl.stop, 11) if width == 11 * K else np.array([], int)
    )
    obs, _ = env.reset(seed=3)
    agents = list(env.possible_agents)
    rng = np.random.default_rng(11)
    O, R, T = [], [], []
    for _ in range(STEPS):
        acts = {}
        for a in env.agents:
            sp = env.action_space(a)
            acts[a] = rng.uniform(sp.low, sp.high).astype(np.float32)
        obs, rew, term, trunc, _ = env.step(acts)
        O.append(
            [
                np.delete(obs.get(a, np.zeros_like(env.observation_space(a).low)), drop)
                for a in agents
            ]
        )
        R.append([rew.get(a, 0.0) for a in agents])
        T.append([term.get(a, True) for a in agents])
    return {
        f"{mode}_obs": np.asarray(O, np.float64),
        f"{mode}_rew": np.asarray(R, np.float64),
        f"{mode}_term": np.asarray(T),
    }


def record_all() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for m in MODES:
        out.update(record(m))
    return out


if __name__ == "__main__":
    out = Path(__file__).with_name("env.npz")
    np.savez_compressed(out, **record_all())
    print(f"wrote {out}")
