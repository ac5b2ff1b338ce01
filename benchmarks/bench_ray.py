"""Ray: evaluation sweep episodes per minute, local harness vs Ray; RLlib sampling.

Two measurements in one run, on this machine:

1. A ``--episodes`` (default 64) episode sweep of the ``paper`` scenario (7 UAVs,
   baseline, turbulence on) through the local harness with ``--workers`` processes
   and through the Ray backend with the same number of workers (a local Ray with
   ``--workers`` CPUs, started before the clock runs: its start-up is reported
   apart; the local pool's process start-up is inside its time). Both get the same
   chunks (the harness's chunking); the metrics must be identical (checked).
   Reported: episodes per minute of each and their ratio (Ray / local), also with
   Ray's start-up counted.
2. RLlib sampling throughput: PPO with one shared policy on ``paper`` through the
   RLlib env wrapper, ``--workers`` env runners; every runner samples
   ``--rllib-steps`` env steps in parallel (``EnvRunner.sample``), timed as a whole:
   agent steps (summed over UAVs) per second. Also the wall time of one
   ``algo.train()`` iteration with ``--rllib-batch`` env steps.

Run: ``python benchmarks/bench_ray.py [--episodes 64] [--time-limit S] [--workers 2]
[--rllib-steps 400] [--rllib-batch 800] [--skip-rllib] [--json PATH]``. A shorter
``--time-limit`` (e.g. 20) gives a quick number; the ratio is what to compare.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from uav_subsume_env.evaluation import evaluate
from uav_subsume_env.evaluation.ray_backend import evaluate_ray, import_ray

LAYERS = ("waypoint", "residual", "collision", "ground", "wind")


def _metrics(res: Any) -> str:
    return json.dumps(
        {"episodes": [m.to_dict() for m in res.episodes], "summary": res.summary},
        sort_keys=True,
    )


def bench_sweep(episodes: int, workers: int, ov: dict, seed: int) -> dict[str, Any]:
    """Local harness vs Ray, same sweep; episodes per minute and their ratio."""
    ray = import_ray()
    t0 = time.perf_counter()
    local = evaluate(
        "paper",
        "baseline",
        episodes,
        seed,
        workers=workers,
        overrides=ov,
        progress=False,
    )
    local_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    ray_start_s = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        remote = evaluate_ray(
            "paper",
            "baseline",
            episodes,
            seed,
            workers=workers,
            overrides=ov,
            progress=False,
        )
        ray_s = time.perf_counter() - t0
    finally:
        ray.shutdown()
    local_epm, ray_epm = 60.0 * episodes / local_s, 60.0 * episodes / ray_s
    return {
        "episodes": episodes,
        "workers": workers,
        "chunk_size": local.config["chunk_size"],
        "local_wall_s": round(local_s, 2),
        "ray_wall_s": round(ray_s, 2),
        "ray_start_s": round(ray_start_s, 2),
        "local_episodes_per_min": round(local_epm, 2),
        "ray_episodes_per_min": round(ray_epm, 2),
        "ratio_ray_over_local": round(ray_epm / local_epm, 3),
        # the local pool's process start-up is inside its wall time; Ray's is not
        "ratio_with_ray_start": round(local_s / (ray_s + ray_start_s), 3),
        "identical_metrics": _metrics(local) == _metrics(remote),
        "success": local.summary["success"]["rate"],
    }


def bench_rllib(
    runners: int, steps: int, batch: int, ov: dict, seed: int
) -> dict[str, Any]:
    """RLlib env-runner sampling (agent steps/s) and one training iteration."""
    ray = import_ray()
    from ray.rllib.algorithms.ppo import PPOConfig

    from uav_subsume_env.envs.rllib import (
        RLLIB_ENV_NAME,
        SHARED_POLICY_ID,
        env_config,
        register_rllib_env,
        shared_policy_mapping,
    )

    ray.init(num_cpus=runners, include_dashboard=False, log_to_driver=False)
    try:
        register_rllib_env()
        conf = (
            PPOConfig()
            .environment(
                RLLIB_ENV_NAME,
                env_config=env_config("paper", {**ov, "layers": LAYERS}),
            )
            .multi_agent(
                policies={SHARED_POLICY_ID}, policy_mapping_fn=shared_policy_mapping
            )
            .env_runners(num_env_runners=runners, num_envs_per_env_runner=1)
            .training(
                train_batch_size_per_learner=batch,
                minibatch_size=max(1, batch // 4),
                num_epochs=1,
            )
            .debugging(seed=seed)
        )
        t0 = time.perf_counter()
        algo = conf.build_algo()
        build_s = time.perf_counter() - t0
        try:
            group = algo.env_runner_group
            group.foreach_env_runner(  # warm-up: first reset, first forward pass
                lambda r: r.sample(num_timesteps=20), local_env_runner=False
            )
            t0 = time.perf_counter()
            out = group.foreach_env_runner(
                lambda r: sum(e.agent_steps() for e in r.sample(num_timesteps=steps)),
                local_env_runner=False,
            )
            sample_s = time.perf_counter() - t0
            agent_steps = int(sum(out))
            t0 = time.perf_counter()
            algo.train()
            iter_s = time.perf_counter() - t0
        finally:
            algo.stop()
    finally:
        ray.shutdown()
    return {
        "env_runners": runners,
        "env_steps_per_runner": steps,
        "agent_steps": agent_steps,
        "sample_wall_s": round(sample_s, 2),
        "agent_steps_per_s": round(agent_steps / sample_s, 1),
        "build_s": round(build_s, 2),
        "train_batch_env_steps": batch,
        "train_iteration_s": round(iter_s, 2),
    }


def main() -> None:
    """Run both measurements; print them (and write JSON with ``--json``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--time-limit", type=float, default=None, help="episode s")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--rllib-steps", type=int, default=400)
    p.add_argument("--rllib-batch", type=int, default=800)
    p.add_argument("--skip-rllib", action="store_true")
    p.add_argument("--json", type=Path, default=None, metavar="PATH")
    args = p.parse_args()
    ov = {} if args.time_limit is None else {"time_limit": args.time_limit}
    ray = import_ray()
    info = {
        "cpus": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
        "ray": ray.__version__,
        "time_limit": args.time_limit,
    }
    print(f"paper scenario, baseline, {info}")
    sweep = bench_sweep(args.episodes, args.workers, ov, args.seed)
    print(
        f"sweep of {sweep['episodes']} episodes, {sweep['workers']} workers "
        f"(chunks of {sweep['chunk_size']}): local {sweep['local_episodes_per_min']}"
        f" episodes/min, Ray {sweep['ray_episodes_per_min']} episodes/min, ratio "
        f"{sweep['ratio_ray_over_local']} (Ray start-up {sweep['ray_start_s']} s "
        f"apart; {sweep['ratio_with_ray_start']} with it); identical metrics: "
        f"{sweep['identical_metrics']}"
    )
    out: dict[str, Any] = {"machine": info, "sweep": sweep}
    if not args.skip_rllib:
        rl = bench_rllib(
            args.workers, args.rllib_steps, args.rllib_batch, ov, args.seed
        )
        print(
            f"RLlib sampling, {rl['env_runners']} env runners: "
            f"{rl['agent_steps_per_s']} agent steps/s ({rl['agent_steps']} in "
            f"{rl['sample_wall_s']} s); one train() iteration of "
            f"{rl['train_batch_env_steps']} env steps: {rl['train_iteration_s']} s"
        )
        out["rllib"] = rl
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
