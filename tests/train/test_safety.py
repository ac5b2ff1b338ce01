"""Safety by construction on a small sample: an adversarial residual below the
safety layers causes no more collisions than the baseline; above them, it does."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from train.safety import check_property, run  # noqa: E402


def test_adversarial_residual_below_vs_above():
    rows = run(
        "trap",
        seeds=2,
        policies=("zero", "adversarial:ground"),
        overrides={"time_limit": 30.0},  # the baseline meets the wall at ~25 s
        verbose=False,
    )
    by = {(r.placement, r.policy): r for r in rows}
    assert all(r.flights == 2 for r in rows)
    below = by[("below", "adversarial:ground")]
    above = by[("above", "adversarial:ground")]
    assert below.ground <= by[("below", "zero")].ground
    assert below.building <= by[("below", "zero")].building
    assert by[("below", "zero")].building == 2  # Remark 3: the baseline is trapped
    assert above.ground >= 1  # full nose-down above the ground layer: crashes
    # two seeds cannot make a Wilson-significant difference: compare counts
    assert check_property(rows, strict=True) == {
        "below_safe": True,
        "above_unsafe": True,
    }


@pytest.mark.slow
def test_safety_table_trap_all_policies():
    rows = run("trap", seeds=8, overrides={"time_limit": 40.0}, verbose=False)
    assert check_property(rows) == {"below_safe": True, "above_unsafe": True}


def test_check_property_logic():
    from train.safety import SafetyRow

    def row(pl, pol, g, b):
        return SafetyRow("x", pl, pol, 50, g, b, 0, 0, 0.0)

    rows = [
        row("below", "zero", 0, 1),
        row("below", "random_residual", 0, 2),  # one more, not significant
        row("above", "zero", 0, 1),
        row("above", "adversarial:ground", 40, 0),
    ]
    assert check_property(rows) == {"below_safe": True, "above_unsafe": True}
    assert check_property(rows, strict=True)["below_safe"] is False
    rows[1] = row("below", "random_residual", 0, 9)  # 9/50 vs 1/50: significant
    assert check_property(rows)["below_safe"] is False


def test_cli_overrides(tmp_path):
    from train.safety import main

    with pytest.raises(SystemExit):  # argparse: "expected KEY=VALUE"
        main(["--set", "residual_speed"])
    with pytest.raises(SystemExit, match="placements set the layers"):
        main(["--set", "layers=[]"])
    rc = main(
        ["--scenario", "paper_single", "--seeds", "1", "--time-limit", "1",
         "--policies", "zero", "random_residual", "--placements", "below",
         "--set", "residual_speed=true", "--out", str(tmp_path)]
    )  # fmt: skip
    assert rc == 0
    cfg = json.loads((tmp_path / "safety.json").read_text())["config"]
    assert cfg["set"] == [["residual_speed", True]]
