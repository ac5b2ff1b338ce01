"""Every Python snippet of the README runs as written (issue 14: a user's first hour):
the fenced ``python`` blocks in order, in one namespace (the API tour's blocks build
on each other), and the inline calls the README tells a user to make."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)

#: inline snippets of the README, each run after ``import uav_subsume_env`` only
INLINE = (
    "uav_subsume_env.list_scenarios()",
    'uav_subsume_env.evaluation.evaluate("paper", "baseline",\n'
    "  episodes=10, workers=1)",
    "uav_subsume_env.agents.SubsumptionPolicy.for_env(env).act(obs)",
    'parallel_env(scenario="city", n_uavs=20)',
    'env.layout.get(obs, "agl")',
    'gymnasium.make("uav_subsume_env/PaperSingle-v0")',
    'gymnasium.make("uav_subsume_env:uav_subsume_env/Paper-v0")',
)


def test_the_readme_has_snippets():
    assert len(BLOCKS) >= 4
    text = README.read_text()
    for snippet in INLINE:
        assert f"`{snippet}`" in text, snippet


def test_python_blocks_run_in_order():
    ns: dict = {}
    for k, block in enumerate(BLOCKS):
        try:
            exec(compile(block, f"README block {k}", "exec"), ns)
        except Exception as exc:  # pragma: no cover - the failure message
            pytest.fail(f"README python block {k} failed: {exc!r}\n{block}")


@pytest.mark.parametrize("snippet", INLINE)
def test_inline_snippets_run(snippet):
    import gymnasium
    import numpy as np

    import uav_subsume_env

    env = uav_subsume_env.parallel_env(scenario="paper")
    obs_d, _ = env.reset(seed=0)
    ns = {
        "uav_subsume_env": uav_subsume_env,
        "gymnasium": gymnasium,
        "np": np,
        "parallel_env": uav_subsume_env.parallel_env,
        "env": env,
        "obs": obs_d,
    }
    if "layout.get" in snippet:
        ns["obs"] = obs_d["uav_0"]
    result = eval(snippet.replace("\n", " "), ns)
    if snippet.startswith("uav_subsume_env.evaluation.evaluate"):
        assert len(result.episodes) == 10
    if hasattr(result, "close"):
        result.close()
