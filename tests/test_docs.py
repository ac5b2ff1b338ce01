"""The docs site's environment pages (``docs/env_pages.py``, plain Python: no MkDocs
needed) are complete: every registered scenario has a page in the nav, and each
page's tables have one row per observation entry and per action entry of the real
env. The Griffe extension that renders the docstrings is checked where Griffe is
installed (the ``docs`` extra)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _load(name: str):
    mod_name = f"uav_subsume_docs_{name}"
    if mod_name in sys.modules:
        return sys.modules[mod_name]
    spec = importlib.util.spec_from_file_location(mod_name, DOCS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def env_pages():
    return _load("env_pages")


@pytest.fixture(scope="module")
def pages(env_pages):
    return env_pages.generate()


def _section(page: str, title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", page, re.S | re.M)
    assert m, f"no section {title!r}"
    return m.group(1)


def _observation_rows(page: str) -> list[list[str]]:
    m = re.search(
        r"<!-- observation-entries: begin -->(.*?)<!-- observation-entries: end -->",
        page,
        re.S,
    )
    assert m, "no observation entry table"
    rows = [x.strip() for x in m.group(1).splitlines() if x.strip().startswith("|")]
    assert rows[0].startswith("| index |") and set(rows[1]) <= set("|-")
    return [[c.strip() for c in r.strip("|").split("|")] for r in rows[2:]]


def test_every_scenario_has_a_page_in_the_nav(pages):
    # the scenarios a user sees (a fresh process: tests register scenarios of their
    # own in this one, which the generator then pages too, but the nav need not list)
    out = subprocess.check_output(
        [
            sys.executable,
            "-c",
            "import json; from uav_subsume_env.envs import list_scenarios; "
            "print(json.dumps(list(list_scenarios())))",
        ],
        text=True,
    )
    names = json.loads(out.strip().splitlines()[-1])
    assert names
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert set(pages) >= {f"envs/{n}.md" for n in names} | {"envs/index.md"}
    for n in names:
        assert f"envs/{n}.md" in nav, f"envs/{n}.md is not in the nav of mkdocs.yml"
        assert f"]({n}.md)" in pages["envs/index.md"]
        assert not (DOCS / "envs" / f"{n}.md").exists(), "generated, not committed"
        page = pages[f"envs/{n}.md"]
        for title in (
            "Description", "Observation Space", "Action Space", "Rewards",
            "Starting State", "Episode End", "Arguments", "Version History",
        ):  # fmt: skip
            assert f"\n## {title}\n" in page, (n, title)


@pytest.mark.parametrize(
    "name",
    ["paper", "paper_single", "city", "city_single", "trap", "geojson", "manhattan"],
)
def test_page_tables_match_the_env(env_pages, pages, name):
    from uav_subsume_env.envs import list_scenarios

    if name not in list_scenarios():
        pytest.skip(f"{name} is not registered")
    info = env_pages.read_env(name)
    page = pages[f"envs/{name}.md"]
    obs = info.main.observation_space
    D = int(obs.shape[0])
    rows = _observation_rows(page)
    assert len(rows) == D
    assert [int(r[0]) for r in rows] == list(range(D))
    assert f"Observation Space | `Box(-inf, inf, ({D},), float32)`" in page
    # every slice of the layout is in the slice table, with its index range
    for f in info.main.layout.fields:
        s = info.main.layout.slices[f.name]
        assert f"| `{f.name}` | {s.start}:{s.stop} |" in page
    # one action row per entry, per mode
    actions = _section(page, "Action Space")
    for mode, mi in info.modes.items():
        part = actions.split(f"**`{mode}`**", 1)[1].split("**`", 1)[0]
        idx = re.findall(r"^\| (\d+) \|", part, re.M)
        assert [int(i) for i in idx] == list(range(int(mi.action_space.shape[0]))), mode
    # every Scenario field is an argument
    args = _section(page, "Arguments")
    for f in dataclasses.fields(info.scenario):
        assert f"| `{f.name}` |" in args, f.name
    # every reward term has its weight
    from uav_subsume_env.envs.observation import REWARD_TERMS

    rewards = _section(page, "Rewards")
    for t in REWARD_TERMS:
        assert re.search(rf"^\| `{t}` \| [-0-9.e]+ \|", rewards, re.M), t


def test_a_slice_without_prose_is_an_error(env_pages, monkeypatch):
    comps = dict(env_pages.COMPONENTS)
    del comps["wind"]
    monkeypatch.setattr(env_pages, "COMPONENTS", comps)
    info = env_pages.read_env("paper")
    with pytest.raises(KeyError, match="wind"):
        env_pages.render_page(info)
    comps["wind"] = env_pages.COMPONENTS["velocity"][:2]
    monkeypatch.setattr(env_pages, "COMPONENTS", comps)
    with pytest.raises(ValueError, match="wind"):
        env_pages.render_page(info)


def test_docstring_rendering():
    pytest.importorskip("griffe")
    rst = _load("griffe_rst")
    text = (
        "See :class:`~a.b.Scenario` and :func:`make <a.make>`.\n\n"
        "Table::\n\n"
        "=====  =====\n"
        "name   what\n"
        "=====  =====\n"
        "``a``  first\n"
        "       more\n"
        "``long_name``  second\n"
        "=====  =====\n\n"
        "No header:\n\n"
        "===  ===\n"
        "x    one\n"
        "===  ===\n\n"
        "Euler [phi, theta, psi] [rad].\n\n"
        "Args:\n"
        "    a, b,\n"
        "        c: three names.\n"
        "Attributes:\n"
        "    x, y (free text\n"
        "    over lines)\n"
    )
    md = rst.rst_to_markdown(text)
    assert "`Scenario`" in md and "`make`" in md and ":class:" not in md
    assert "Table:\n" in md
    assert "| ``a`` | first more |" in md
    assert "| ``long_name`` | second |" in md
    assert "| x | one |" in md and "=" not in md
    assert "[phi, theta, psi] \\[rad]" in md
    assert "    a, b, c: three names." in md
    assert "**Attributes:** x, y (free text over lines)" in md
