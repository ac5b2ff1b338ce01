"""The ``uav-subsume`` command line: one entry point, one subcommand per job.

Subcommands: ``evaluate`` (many seeded episodes in parallel; JSON, CSV and a table),
``render`` (figures and an animation of one seeded episode), ``scenarios`` (the
registered scenarios), ``demo`` (the physics demo) and, from a checkout, ``train``
(the options of ``python -m train``; the training code in ``train/`` is not
installed with the package, and this package does not import it: it is looked up
when the parser is built).

Bad arguments give a one-line error and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.machinery
import importlib.util
import json
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn

from uav_subsume_env import demo
from uav_subsume_env._atomic import atomic_write_text
from uav_subsume_env.overrides import add_import_option, import_modules, parse_override

#: One-line descriptions of the built-in scenarios (others: built from their fields).
SCENARIO_DESCRIPTIONS: dict[str, str] = {
    "paper": "the paper's run: 7 UAVs through 14 buildings to a waypoint at 1000 m, "
    "10 m/s wind + Dryden, 200 s",
    "paper_single": "the paper's map with one UAV (the middle start), no traffic",
    "city": "seeded procedural city, 8 UAVs (n_uavs up to 50) crossing west to east",
    "city_single": "the procedural city with one UAV",
    "trap": "Remark 3 pocket: one UAV flying into a U of buildings",
    "geojson": "the bundled example GeoJSON city, 4 UAVs crossing it",
}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: error: ...``), status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _int_at_least(text: str, lo: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < lo:
        raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
    return v


def _nonneg_int(text: str) -> int:
    return _int_at_least(text, 0)


def _pos_int(text: str) -> int:
    return _int_at_least(text, 1)


def _pos_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return v


def _jitter(text: str) -> tuple[float, float, float]:
    """``POS[,ALT[,HDG]]``: metres, metres, degrees -> (m, m, rad)."""
    parts = [p for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected POS[,ALT[,HDG_DEG]] numbers, got {text!r}"
        ) from None
    if not 1 <= len(vals) <= 3 or any(not math.isfinite(v) or v < 0 for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected 1 to 3 numbers >= 0 (POS m, ALT m, HDG deg), got {text!r}"
        )
    vals += [0.0] * (3 - len(vals))
    return (vals[0], vals[1], math.radians(vals[2]))


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by evaluate and render (what to fly)."""
    from uav_subsume_env.evaluation import policy_names

    p.add_argument(
        "--scenario",
        default="paper",
        help="registered scenario name (see 'uav-subsume scenarios') or a .json file "
        "written by Scenario.save; default paper",
    )
    pols = ", ".join(policy_names())
    p.add_argument(
        "--policy",
        default="baseline",
        help=f"policy spec NAME or NAME:ARG; registered: {pols} (default baseline)",
    )
    p.add_argument(
        "--jitter",
        type=_jitter,
        default=None,
        metavar="POS[,ALT[,HDG]]",
        help="uniform start jitter half-widths: horizontal position [m], altitude "
        "[m], heading [deg], e.g. 20,10,5 (default: the scenario's)",
    )
    p.add_argument(
        "--no-turbulence",
        action="store_true",
        help="switch the Dryden turbulence off (mean wind only)",
    )
    p.add_argument(
        "--time-limit",
        type=_pos_float,
        default=None,
        metavar="S",
        help="episode length [s] (default: the scenario's; paper 200)",
    )
    p.add_argument(
        "--set",
        type=parse_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="any other scenario field, e.g. --set r_uav=15 (repeatable; VALUE is "
        "JSON when it parses)",
    )
    add_import_option(
        p,
        "a module that registers guidance layers or scenarios, e.g. --import "
        "mylab.layers --set "
        '\'layers=["waypoint","mylayer","collision","ground","wind"]\'',
    )
    p.add_argument(
        "--engine",
        choices=("auto", "env", "batched"),
        default="auto",
        help="auto (default): batched (a chunk of episodes side by side in one "
        "simulator) in the residual action mode, else the PettingZoo env one "
        "episode at a time; results are identical",
    )
    p.add_argument(
        "--record-every",
        type=_pos_int,
        default=10,
        metavar="N",
        help="keep a sample every N physics substeps (minima stay exact); default 10",
    )


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    ov = dict(args.overrides)
    if args.no_turbulence:
        ov["turbulence"] = False
    if args.time_limit is not None:
        ov["time_limit"] = args.time_limit
    if args.jitter is not None:
        ov["start_jitter"] = args.jitter
    return ov


def _check_scenario(name: str) -> None:
    from uav_subsume_env.envs.scenario import list_scenarios

    names = list_scenarios()
    if name.endswith(".json") and name not in names:  # a saved Scenario: check it
        from uav_subsume_env.envs.scenario import Scenario

        Scenario.load(name)
        return
    if name not in names:
        raise ValueError(f"unknown scenario {name!r}; registered: {', '.join(names)}")


def run_evaluate(args: argparse.Namespace) -> int:
    """``uav-subsume evaluate``: many seeded episodes; write and print the results."""
    from uav_subsume_env.evaluation import evaluate

    _check_scenario(args.scenario)
    kwargs: dict[str, Any] = dict(
        scenario=args.scenario,
        policy=args.policy,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        overrides=_overrides(args),
        engine=args.engine,
        record_every=args.record_every,
        progress=not args.quiet,
        chunk_size=args.chunk_size,
        out_dir=args.out,
        resume=args.resume,
    )
    try:
        if args.backend == "ray":
            from uav_subsume_env.evaluation.ray_backend import evaluate_ray

            res = evaluate_ray(
                address=args.ray_address, num_cpus=args.ray_num_cpus, **kwargs
            )
        else:
            if args.ray_address is not None or args.ray_num_cpus is not None:
                raise ValueError("--ray-address and --ray-num-cpus need --backend ray")
            res = evaluate(**kwargs)
    except KeyboardInterrupt:
        from uav_subsume_env.evaluation.harness import PARTIAL_DIR

        partial = Path(args.out) / PARTIAL_DIR
        n = len(list(partial.glob("chunk_*.pkl"))) if partial.is_dir() else 0
        again = " ".join(a for a in sys.argv[1:] if a != "--resume")
        print(
            f"\ninterrupted: {n} finished chunks are saved in {partial}; "
            f"resume with: uav-subsume {again} --resume",
            file=sys.stderr,
        )
        return 130
    out = Path(args.out)
    paths = {
        k: out / n
        for k, n in (
            ("json", "summary.json"),
            ("uav_csv", "uavs.csv"),
            ("episode_csv", "episodes.csv"),
            ("run", "run.json"),
        )
    }
    title = (
        f"{args.scenario} / {args.policy}: {args.episodes} episodes, seeds "
        f"{res.config['seeds']}, {res.config['workers']} workers, "
        f"{res.wall_time:.0f} s"
    )
    print(res.table(title))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    if args.figures:
        from uav_subsume_env.evaluation import record_episode, render_figures

        worst = _worst_seed(res)
        rec = record_episode(
            args.scenario,
            worst,
            args.policy,
            _overrides(args),
            args.record_every,
            args.engine,
        )
        figs = render_figures(rec, Path(args.out) / "figures", prefix=f"seed{worst}_")
        print(f"figures of seed {worst}: {Path(args.out) / 'figures'}")
        del figs
        from uav_subsume_env.evaluation.replay_html import write_html_replay

        page = Path(args.out) / "figures" / f"{args.scenario}_seed{worst}_replay.html"
        print(f"3-D replay of seed {worst}: {write_html_replay(rec, page)}")
    return 0


def _worst_seed(res: Any) -> int:
    """A failed seed if any, else the one with the closest UAV-UAV approach."""
    failed = [e for e in res.episodes if not e.success]
    if failed:
        return int(failed[0].seed)
    return int(min(res.episodes, key=lambda e: e.min_uav_distance).seed)


def run_render(args: argparse.Namespace) -> int:
    """``uav-subsume render``: figures and an animation of one seeded episode."""
    from uav_subsume_env.evaluation import (
        animate_episode,
        episode_metrics,
        record_episode,
        render_figures,
    )
    from uav_subsume_env.evaluation.animation import mp4_available

    _check_scenario(args.scenario)
    formats = tuple(f.strip().lower() for f in args.formats.split(",") if f.strip())
    bad = [f for f in formats if f not in ("png", "pdf", "svg")]
    if bad or not formats:
        raise ValueError(
            f"--formats must be a list of png, pdf, svg; got {args.formats!r}"
        )
    if args.html is not None and args.html.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--html must name an .html file, got {str(args.html)!r}")
    rec = record_episode(
        args.scenario,
        args.seed,
        args.policy,
        _overrides(args),
        args.record_every,
        args.engine,
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prefix = f"{args.scenario}_seed{args.seed}_"
    figs = render_figures(rec, out, formats, prefix=prefix)
    written = [p for ps in figs.values() for p in ps]
    if args.save_record:
        written.append(rec.save(out / f"{prefix}record.npz"))
    if args.animation != "none":
        kinds = {"gif": ["gif"], "mp4": ["mp4"], "both": ["gif", "mp4"]}[args.animation]
        for k in kinds:
            if k == "mp4" and not mp4_available():
                print("note: ffmpeg not found, MP4 skipped", file=sys.stderr)
                continue
            written.append(
                animate_episode(
                    rec,
                    out / f"{prefix}episode.{k}",
                    fps=args.fps,
                    max_frames=args.frames,
                )
            )
    if args.html is not None:
        from uav_subsume_env.evaluation.replay_html import write_html_replay

        args.html.parent.mkdir(parents=True, exist_ok=True)
        written.append(write_html_replay(rec, args.html))
    m = episode_metrics(rec)
    summary = m.to_dict()
    summary["figures"] = [str(p) for p in written]
    atomic_write_text(
        out / f"{prefix}metrics.json", json.dumps(summary, indent=2) + "\n"
    )
    arrived = sum(u.reached for u in m.uavs)
    print(
        f"{args.scenario} seed {args.seed}: success={m.success}, "
        f"{arrived}/{len(m.uavs)} arrived, min UAV distance "
        f"{m.min_uav_distance:.1f} m, min wall clearance {m.min_wall_clearance:.1f} m, "
        f"min AGL {m.min_agl:.1f} m"
    )
    for p in written:
        print(f"wrote {p}")
    return 0


def run_scenarios(args: argparse.Namespace) -> int:
    """``uav-subsume scenarios``: one line per registered scenario."""
    from uav_subsume_env.envs.scenario import get_scenario, list_scenarios

    names = list_scenarios()
    width = max(len(n) for n in names)
    for name in names:
        desc = SCENARIO_DESCRIPTIONS.get(name)
        if desc is None or args.verbose:
            sc = get_scenario(name)
            facts = (
                f"layout {sc.layout}, {sc.n_uavs} UAV(s), {sc.time_limit:g} s, "
                f"mode {sc.action_mode}"
            )
            desc = f"{desc} [{facts}]" if desc else facts
        print(f"{name:<{width}}  {desc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    parser = _Parser(
        prog="uav-subsume",
        description="Fixed-wing UAV teams in cities: subsumption guidance, "
        "evaluation and residual RL.",
    )
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=_Parser
    )

    p_eval = sub.add_parser(
        "evaluate",
        help="run a policy on a scenario over many seeds; JSON, CSV and a table",
        description="Fly EPISODES seeded episodes (seeds SEED, SEED+1, ...) of a "
        "scenario with a policy in parallel worker processes; write summary.json, "
        "uavs.csv and episodes.csv to --out and print success and collision rates "
        "(95 % Wilson intervals) and the closest approaches. The seed drives the "
        "turbulence and, with --jitter, the start jitter.",
    )
    _add_run_arguments(p_eval)
    p_eval.add_argument(
        "--episodes", type=_pos_int, default=50, help="number of episodes (default 50)"
    )
    p_eval.add_argument(
        "--seed", type=_nonneg_int, default=0, help="first seed (default 0)"
    )
    p_eval.add_argument(
        "--workers",
        type=_pos_int,
        default=None,
        help="worker processes (default: all cores; 1: in this process)",
    )
    p_eval.add_argument(
        "--out", type=Path, default=Path("out/evaluate"), help="output folder"
    )
    p_eval.add_argument(
        "--figures",
        action="store_true",
        help="also draw the figures and the 3-D replay page (.html) of the worst "
        "seed into OUT/figures",
    )
    p_eval.add_argument("--quiet", action="store_true", help="no progress bar")
    p_eval.add_argument(
        "--chunk-size",
        type=_pos_int,
        default=None,
        metavar="N",
        help="episodes per worker task, the unit kept for --resume (default: "
        "balanced over the workers, at most 25)",
    )
    p_eval.add_argument(
        "--resume",
        action="store_true",
        help="continue the unfinished run in --out (same arguments): each finished "
        "chunk of episodes is kept in OUT/.partial as it completes; the files equal "
        "an uninterrupted run's",
    )
    p_eval.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local (default): worker processes on this machine; ray: one Ray task "
        "per chunk of episodes (needs the ray extra), identical results",
    )
    p_eval.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: an existing Ray cluster (auto, HOST:6379, "
        "ray://HOST:10001); default: start a local Ray",
    )
    p_eval.add_argument(
        "--ray-num-cpus",
        type=_pos_int,
        default=None,
        metavar="N",
        help="with --backend ray: CPUs of the local Ray started (default: all)",
    )
    p_eval.set_defaults(func=run_evaluate)

    p_render = sub.add_parser(
        "render",
        help="figures (top view, time series, 3-D) and an animation of one episode",
        description="Fly one seeded episode and draw the top view (like the paper's "
        "Fig. 2), the distance and altitude time series (Fig. 3), a 3-D view, the "
        "task activity chart and an animated top view (GIF; MP4 with ffmpeg).",
    )
    _add_run_arguments(p_render)
    p_render.add_argument(
        "--seed", type=_nonneg_int, default=0, help="episode seed (default 0)"
    )
    p_render.add_argument(
        "--out", type=Path, default=Path("out/render"), help="output folder"
    )
    p_render.add_argument(
        "--formats",
        default="png,pdf",
        help="figure formats, comma-separated from png, pdf, svg (default png,pdf)",
    )
    p_render.add_argument(
        "--animation",
        choices=("gif", "mp4", "both", "none"),
        default="gif",
        help="animation format (default gif; mp4 needs ffmpeg)",
    )
    p_render.add_argument(
        "--fps", type=_pos_int, default=15, help="animation frames per second"
    )
    p_render.add_argument(
        "--frames",
        type=_pos_int,
        default=150,
        help="at most this many animation frames",
    )
    p_render.add_argument(
        "--save-record",
        action="store_true",
        help="also save the episode record (.npz) to redraw without re-flying",
    )
    p_render.add_argument(
        "--html",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write an interactive 3-D replay page (self-contained .html)",
    )
    p_render.set_defaults(func=run_render)

    p_scen = sub.add_parser(
        "scenarios",
        help="list the registered scenarios",
        description="List the registered scenarios with a one-line description.",
    )
    p_scen.add_argument(
        "--verbose", "-v", action="store_true", help="add layout, UAVs, time limit"
    )
    p_scen.set_defaults(func=run_scenarios)

    p_demo = sub.add_parser(
        "demo",
        help="fly aircraft through a turn and a climb in turbulent wind (physics demo)",
        description="Fly aircraft with the autopilot through a coordinated 90 degree "
        "turn and a 10 degree climb in a 10 m/s mean wind with Dryden turbulence; "
        "write demo_flight.png and demo_summary.json to --out.",
    )
    demo.add_demo_arguments(p_demo)
    p_demo.set_defaults(func=demo.run_demo)

    try:
        train_cli, why = _training_cli(), TRAIN_MISSING
    except Exception as exc:  # there, but broken: other commands still work
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        train_cli = None
        why = f"uav-subsume train: error: the training code does not import: {msg}"
    if train_cli is None:
        # any arguments, --help included, get the one line saying why not
        p_train = sub.add_parser(
            "train",
            help="train a residual layer (needs the training code of a checkout)",
            add_help=False,
        )
        p_train.set_defaults(
            func=functools.partial(_train_unavailable, why), any_arguments=True
        )
    else:
        p_train = sub.add_parser(
            "train",
            help="train a residual layer with stable-baselines3 or RLlib (from a "
            "checkout)",
            description="Train a residual task (PPO/SAC/...) from a config file in "
            "train/configs/ with stable-baselines3, or with RLlib on Ray (--backend "
            "rllib); same options as 'python -m train'. Needs the checkout's "
            "train/ folder (run from the repository root).",
        )
        train_cli.add_arguments(p_train)
        p_train.set_defaults(func=train_cli.run)
    return parser


#: What ``uav-subsume train`` prints where the training code is not there.
TRAIN_MISSING = (
    "uav-subsume train needs the training code, which is not installed with the "
    "package: clone the repository and run `python -m train ...` (or `uav-subsume "
    "train ...`) from its root"
)


def _training_cli() -> ModuleType | None:
    """The checkout's training command line ``train.cli`` (``add_arguments``,
    ``run``), or None where there is none.

    ``train/`` is not installed with the package. It is used where ``train`` is
    importable as it is (``PYTHONPATH``, ``python -m uav_subsume_env.cli`` from the
    repository root), else where the current directory is a checkout (``train/``
    beside ``uav_subsume_env/``): the package is then loaded from there under its
    own name, without adding the directory to the import path.
    """
    try:
        found = importlib.util.find_spec("train") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        here = Path.cwd()
        if not (
            (here / "train" / "cli.py").is_file()
            and (here / "uav_subsume_env").is_dir()
        ):
            return None
        spec = importlib.machinery.PathFinder.find_spec("train", [str(here)])
        if spec is None or spec.loader is None:
            return None
        package = importlib.util.module_from_spec(spec)
        sys.modules["train"] = package
        try:
            spec.loader.exec_module(package)
        except BaseException:
            sys.modules.pop("train", None)
            raise
    try:
        train_cli = importlib.import_module("train.cli")
    except ModuleNotFoundError as exc:
        if exc.name in ("train", "train.cli"):
            return None  # a ``train`` package that is not this project's
        raise
    if not (
        callable(getattr(train_cli, "add_arguments", None))
        and callable(getattr(train_cli, "run", None))
    ):
        return None
    return train_cli


def _train_unavailable(why: str, args: argparse.Namespace) -> int:
    print(why, file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit status."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "any_arguments", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        import_modules(getattr(args, "imports", None) or ())
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"uav-subsume {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError, TypeError, OSError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
        print(f"uav-subsume {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception as exc:  # never a traceback at the command line
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        print(
            f"uav-subsume {args.command}: internal error: {type(exc).__name__}: {msg}",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
