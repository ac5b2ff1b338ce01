"""What made a result: the package version, the git commit, the library versions,
the command line and the fully resolved scenario (every field, the guidance config
with its governor, the simulator config). Results files (``summary.json``,
``compare.json``, ``safety.json``) record :func:`provenance` so that a figure can be
traced to the code and configuration that produced it (issue 14).
"""

from __future__ import annotations

import dataclasses
import math
import platform
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["git_commit", "plain", "provenance", "scenario_record"]


def plain(obj: Any) -> Any:
    """JSON-ready copy: dataclasses and NamedTuples as dicts, arrays as lists,
    non-finite floats as strings ("inf", "nan")."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return {k: plain(v) for k, v in zip(obj._fields, obj)}
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy arrays and scalars
        return plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, bool | int | float | str) or obj is None:
        return obj
    return repr(obj)


def git_commit(path: str | Path | None = None) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout holding
    ``path`` (default: this package); ``None``s outside a git checkout."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": sha or None, "dirty": bool(status.strip())}


def scenario_record(scenario: Any) -> dict[str, Any]:
    """Every field of a resolved :class:`~uav_subsume_env.envs.scenario.Scenario`,
    plus the configs built from it: ``guidance_config`` (with the governor and the
    overrides applied), ``sim_config`` (airframe, autopilot gains, wind, box) and the
    resolved ``layers``."""
    rec = plain(scenario)
    rec["resolved_layers"] = list(scenario.resolved_layers)
    rec["guidance_config"] = plain(scenario.guidance_config)
    rec["sim_config"] = plain(scenario.sim_config)
    return rec


def provenance(scenario: Any = None, **extra: Any) -> dict[str, Any]:
    """The record of one run (see the module docstring); ``extra`` entries (for
    example every ``--set`` as given) are added as they are."""
    import numba
    import numpy

    from ._version import __version__

    out: dict[str, Any] = {
        "package_version": __version__,
        "git": git_commit(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
        "command": list(sys.argv),
    }
    out.update({k: plain(v) for k, v in extra.items()})
    if scenario is not None:
        out["scenario"] = scenario_record(scenario)
    return out
