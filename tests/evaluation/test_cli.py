"""The CLI on tiny runs: valid JSON, CSV and figure files; one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uav_subsume_env.cli import main


def test_evaluate_writes_json_csv(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main([
        "evaluate", "--episodes", "2", "--workers", "1", "--time-limit", "0.5",
        "--jitter", "10,5,2", "--out", str(out), "--quiet",
    ])  # fmt: skip
    assert rc == 0
    doc = json.loads((out / "summary.json").read_text())
    assert doc["aggregate"]["episodes"] == 2
    assert doc["config"]["overrides"]["time_limit"] == 0.5
    assert len(doc["config"]["overrides"]["start_jitter"]) == 3
    assert {"k", "n", "rate", "low", "high"} <= set(doc["aggregate"]["success"])
    rows = list(csv.DictReader((out / "uavs.csv").open()))
    assert len(rows) == 14 and rows[0]["agent"] == "uav_0"
    eps = list(csv.DictReader((out / "episodes.csv").open()))
    assert [r["seed"] for r in eps] == ["0", "1"]
    printed = capsys.readouterr().out
    assert "success (all arrive, no collision)" in printed


def test_render_writes_figures_and_animation(tmp_path, capsys):
    out = tmp_path / "render"
    rc = main([
        "render", "--seed", "2", "--time-limit", "0.5", "--out", str(out),
        "--formats", "png,pdf", "--frames", "4", "--save-record",
    ])  # fmt: skip
    assert rc == 0
    stem = "paper_seed2_"
    for name in ("top_view", "time_series", "view_3d", "activity"):
        for ext in ("png", "pdf"):
            f = out / f"{stem}{name}.{ext}"
            assert f.stat().st_size > 1000, f
    assert (out / f"{stem}top_view.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / f"{stem}top_view.pdf").read_bytes()[:4] == b"%PDF"
    assert (out / f"{stem}episode.gif").read_bytes()[:3] == b"GIF"
    metrics = json.loads((out / f"{stem}metrics.json").read_text())
    assert metrics["seed"] == 2 and len(metrics["uavs"]) == 7
    assert (out / f"{stem}record.npz").exists()


def test_scenarios_lists_paper(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("paper ") for line in lines)


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "--episodes", "0"],
        ["evaluate", "--workers", "two"],
        ["evaluate", "--scenario", "nope", "--quiet"],
        ["evaluate", "--set", "nope=1", "--episodes", "1", "--quiet"],
        ["render", "--jitter", "1,2,3,4"],
        ["render", "--formats", "jpg", "--time-limit", "0.1"],
        ["frobnicate"],
    ],
)
def test_bad_arguments_one_line_error(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert "Traceback" not in err[0]


@pytest.mark.parametrize("value", ["0", "-1"])
def test_episodes_bound_is_named_as_it_is(value, capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--episodes", value])
    assert f"expected an integer >= 1, got {value}" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["evaluate", "render", "scenarios", "demo"])
def test_help_is_complete(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert text.count("--") >= (2 if command == "scenarios" else 4)


ROOT = Path(__file__).resolve().parents[2]
# -I: the current directory is not on the import path, as for the console script
_MAIN = "from uav_subsume_env.cli import main; raise SystemExit(main())"


def _cli(args, cwd):
    return subprocess.run(
        [sys.executable, "-I", "-c", _MAIN, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_train_from_a_checkout_has_the_training_options():
    out = _cli(["train", "--help"], ROOT)
    assert out.returncode == 0, out.stderr
    assert "--config" in out.stdout and "--backend" in out.stdout


@pytest.mark.parametrize(
    "args", [["train", "--config", "x.toml"], ["train", "--help"], ["train"]]
)
def test_train_outside_a_checkout_says_how_in_one_line(args, tmp_path):
    out = _cli(args, tmp_path)
    assert out.returncode != 0
    err = out.stderr.strip().splitlines()
    assert len(err) == 1, err
    assert "clone the repository" in err[0] and "python -m train" in err[0]
    assert out.stdout == ""


def test_other_commands_outside_a_checkout(tmp_path):
    out = _cli(["scenarios"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert "paper" in out.stdout
