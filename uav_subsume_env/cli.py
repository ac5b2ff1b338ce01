"""The ``uav-subsume`` command line: one entry point, one subcommand per job.

Bad arguments give a one-line error and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from uav_subsume_env import demo


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    parser = argparse.ArgumentParser(
        prog="uav-subsume",
        description="Fixed-wing UAV teams in cities: subsumption guidance, "
        "evaluation and residual RL.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p_demo = sub.add_parser(
        "demo",
        help="fly aircraft through a turn and a climb in turbulent wind (physics demo)",
        description="Fly aircraft with the autopilot through a coordinated 90 degree "
        "turn and a 10 degree climb in a 10 m/s mean wind with Dryden turbulence; "
        "write demo_flight.png and demo_summary.json to --out.",
    )
    demo.add_demo_arguments(p_demo)
    p_demo.set_defaults(func=demo.run_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"uav-subsume {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
