"""train.compare: the interval arithmetic against published values, and end to end."""

from __future__ import annotations

import json
import math

import pytest

from train.compare import compare, newcombe_interval, paired_bootstrap


@pytest.mark.parametrize(
    "k1, n1, k2, n2, expected",
    [
        # Newcombe (1998), Stat. Med. 17:873, Table II, method 10
        (56, 70, 48, 80, (0.0524, 0.3339)),
        (9, 10, 3, 10, (0.1705, 0.8090)),
    ],
)
def test_newcombe_matches_the_published_intervals(k1, n1, k2, n2, expected):
    d, lo, hi = newcombe_interval(k1, n1, k2, n2)
    assert d == pytest.approx(k1 / n1 - k2 / n2)
    assert (round(lo, 4), round(hi, 4)) == expected


def test_paired_bootstrap():
    assert paired_bootstrap([2.0] * 7) == (2.0, 2.0, 2.0)
    m, lo, hi = paired_bootstrap([-1.0, 0.0, 1.0, 2.0] * 10, seed=3)
    assert m == pytest.approx(0.5) and lo < 0.5 < hi
    assert paired_bootstrap([1.0, 2.0], seed=1) == paired_bootstrap([1.0, 2.0], seed=1)
    assert all(math.isnan(v) for v in paired_bootstrap([]))
    with pytest.raises(ValueError, match="finite"):
        paired_bootstrap([1.0, math.nan])


def test_compare_a_policy_with_itself_is_zero(tmp_path):
    # "zero" is the baseline in the residual action mode: identical flights
    ov = {"time_limit": 3.0, "start_jitter": [20.0, 5.0, 0.05]}
    rep = compare("paper", "zero", "baseline", 2, 4, ov, workers=1, out=tmp_path)
    for r in rep["rates"]:
        assert r["k_base"] == r["k_cand"] and r["n"] == 14 and r["diff"] == 0
        assert r["low"] <= 0 <= r["high"]
    assert (tmp_path / "compare.md").read_text().startswith("baseline = `baseline`")
    assert json.loads((tmp_path / "compare.json").read_text())["episodes"] == 2
    assert (tmp_path / "candidate" / "uavs.csv").is_file()
