"""``KEY=VALUE`` overrides of scenario fields from the command line.

Below the command lines that read them: the ``uav-subsume`` CLI
(:mod:`uav_subsume_env.cli`, ``--set``) and the checkout's ``train`` scripts
(``python -m train.compare``, ``python -m train.safety``) import it from here.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["parse_override"]


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (argparse type); VALUE parsed as JSON when it can be (numbers,
    lists as tuples, true, objects), else kept as the string.

    >>> parse_override("r_uav=15")
    ('r_uav', 15)
    >>> parse_override("start_jitter=[20, 10, 0]")
    ('start_jitter', (20, 10, 0))
    >>> parse_override("layout=paper")
    ('layout', 'paper')
    """
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    if isinstance(parsed, list):
        parsed = tuple(parsed)
    return key.strip(), parsed


def add_import_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--import MODULE`` (repeatable, into ``imports``): modules to import first,
    e.g. one that registers guidance layers; ``what`` ends the help text."""
    p.add_argument(
        "--import",
        action="append",
        default=[],
        metavar="MODULE",
        dest="imports",
        help=f"import MODULE first (repeatable): {what}",
    )


def import_modules(modules: list[str] | tuple[str, ...]) -> None:
    """Import each module of ``--import``.

    Raises:
        ValueError: one that does not import (one line, naming it).
    """
    import importlib

    for module in modules or ():
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise ValueError(f"--import {module}: {e}") from None
