"""The environment pages of the docs site, generated from the code.

One page per registered scenario, in the form of Gymnasium's and PettingZoo's env
pages: a header table (spaces, agents, import, ``gymnasium.make`` id,
``parallel_env(...)`` call), then description, observation, action, rewards, starting
state, episode end, arguments and version history. Everything a page says about
spaces, slices, bounds, weights, limits, starts and fields is read from a real env
(:class:`~uav_subsume_env.envs.parallel.UavSubsumeParallelEnv`, built in every action
mode) and from the :class:`~uav_subsume_env.envs.scenario.Scenario`; only the prose
(:data:`PROSE`, the meaning of each observation entry in :data:`COMPONENTS`) is
written here by hand, and a slice or reward term without its prose is an error, so
the pages cannot drift from the code.

Plain Python (no MkDocs needed): ``docs/hooks.py`` calls :func:`generate` during
``mkdocs build``; ``tests/test_docs.py`` checks the pages; ``python docs/env_pages.py
--out DIR`` writes them for reading.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("residual", "guidance", "surfaces")

#: Hand-written prose per built-in scenario: a one-line summary and the description.
#: Numbers quoted here come from REPRODUCTION.md and docs/results/rl/README.md.
PROSE: dict[str, dict[str, str]] = {
    "paper": {
        "summary": "The paper's run: 7 UAVs cross 14 buildings in a 10 m/s wind with "
        "Dryden turbulence.",
        "description": """\
The seven-UAV urban run of the paper (section 4, Figs. 2-3), on the layout that the
paper does not give and this project proposes: 14 buildings of 100 m x 100 m, 90 to
200 m tall, in four columns between E = 900 m and E = 2500 m; seven UAVs 150 m apart
at 100 m altitude heading east; a first waypoint **on the ground** east of the city
(so that ground avoidance holds the UAVs about 40 m above the ground on the way,
switched within 300 m) and a second one at 1000 m altitude (arrival within 100 m).
Mean wind 10 m/s from the south (NED [10, 0, 0]) plus Dryden turbulence, 40 m AGL to
keep, 5 m obstacle clearance, a 10 m protective sphere per UAV, V_d = 50 m/s,
200 s, no start jitter: the seed drives the turbulence only.

With the default layers (the paper's four plus the `uav` layer) the baseline flies
500 of 500 turbulence seeds and 500 of 500 start-jitter seeds without a collision;
with the paper's four layers alone it succeeds on 79 of 100 seeds, mostly failing on
UAV-UAV encounters ([Reproducing the paper](../results/reproduction.md), which also
shows the paper's Figs. 2-3 redrawn for two seeds of the paper's layers).
""",
    },
    "paper_single": {
        "summary": "The paper's map with one UAV (the middle start) and no other "
        "traffic.",
        "description": """\
The map, wind, waypoints and limits of [`paper`](paper.md) with UAV 3 only (the
middle start, N = 0): a single aircraft crossing the city, first down toward the
ground waypoint, then up to 1000 m. This is the map of the second residual-RL task
(`train/configs/paper_fast_ppo.toml`: arrive sooner with a residual slot below the
safety layers and an airspeed offset, `residual_speed=True`); the shipped model
arrives 9.0 s sooner on average ([8.4, 9.6], 50 seeds) with no collision
([Residual RL results](../results/residual-rl.md)).
""",
    },
    "city": {
        "summary": "A seeded procedural city crossed west to east by a team "
        "(8 UAVs by default, up to 50).",
        "description": """\
A grid city of box buildings 50 to 220 m tall on 120 m blocks with 60 m streets,
drawn from a seed (`seed=`, default 0; the same seed gives the same map). The team
starts in a lattice west of the map (columns of 10 UAVs 120 m apart along north,
columns 150 m apart, altitudes alternating 100 and 130 m), each with its own waypoint
500 m east of the map at its own north and altitude, and has 120 s to cross, with
a uniform start jitter of 10 m, 5 m and 3 degrees. City streets are narrower than the
turning diameter, so the factory lengthens the detection box to what a climb over the
tallest roof of the flight band needs (laid along the ground track); the page's
numbers below show the resulting guidance overrides.

Over 200 seeds the baseline had 1 UAV flight with a collision of 1,600 with 8 UAVs,
and 4 of 4,000 with 20 UAVs (`parallel_env("city", n_uavs=20)`;
[Reproducing the paper](../results/reproduction.md)).
""",
    },
    "city_single": {
        "summary": "The procedural city with one UAV.",
        "description": """\
The map, start lattice, jitter and limits of [`city`](city.md) with a single UAV
(100 m altitude, on the map's centre line), the setting for training or testing one
aircraft among buildings without traffic. Over 200 seeds the baseline flew every
flight without a collision ([Reproducing the paper](../results/reproduction.md)).
""",
    },
    "trap": {
        "summary": "The paper's Remark 3: one UAV flies into a U-shaped pocket of "
        "buildings.",
        "description": """\
The case the paper's Remark 3 warns about: a U of three 200 m buildings (inner width
240 m, depth 300 m) opening west, toward a UAV at 100 m altitude whose waypoint lies
behind the pocket's back wall. Waypoint tracking leads straight into the pocket,
where local collision avoidance is trapped. The flyability check reports it as not
flyable (on purpose): the baseline hits a building on every seed.

This is the first residual-RL task (`train/configs/trap_escape_ppo.toml`): a learned
rotation below the safety layers takes the baseline from 0 of 50 arrivals to 50 of
50 ([Residual RL results](../results/residual-rl.md)).
""",
    },
    "geojson": {
        "summary": "The bundled example GeoJSON city, crossed by 4 UAVs.",
        "description": """\
A small synthetic city shipped with the package as a GeoJSON file
(`uav_subsume_env/world/data/example_city.geojson`, this project's own), read by
`world.load_geojson` like any OpenStreetMap export: the template for
[adding a city](../how-to/add-city.md). Four UAVs start in a lattice west of the
footprints and cross to a waypoint east of them. Pass `source=` (a path or a JSON
string) to `geojson_scenario` for any other file. Over 16 seeds the 64 flights all
arrived without a collision ([Reproducing the paper](../results/reproduction.md)).
""",
    },
    "manhattan": {
        "summary": "1,239 real buildings of Manhattan's Upper East Side, crossed "
        "west to east by a team.",
        "description": """\
About 1.05 km x 0.90 km of the Upper East Side of Manhattan: 1,239 building
footprints from OpenStreetMap with their heights (up to 160 m, median 17.6 m; the 9
with neither a height nor a levels tag get 20 m, the one self-intersecting footprint
is replaced by its convex hull, courtyards are filled). Eight UAVs (`n_uavs=`, up to
50) start in a lattice west of the district at 100 and 130 m, among roofs below and
above that band, with the city's start jitter, and cross it eastward to a waypoint
500 m beyond it.

Over 200 seeds all 1,600 flights arrived without a collision (closest wall approach
16.8 m at worst); the closed loop runs at 0.82 of the paper map's speed per aircraft
([Reproducing the paper](../results/reproduction.md)).

!!! note "Map data: (c) OpenStreetMap contributors, ODbL"
    `uav_subsume_env/world/data/manhattan_upper_east_side.geojson` is a database
    derived from OpenStreetMap, available under the Open Database License (ODbL 1.0,
    <https://opendatacommons.org/licenses/odbl/1-0/>). Anything that ships it or a
    database derived from it must give the same attribution and keep it under the
    ODbL.
""",
    },
}

#: What each entry of a slice's last axis is: ``(label, unit, scale)`` per entry
#: (``scale`` as the power of two the quantity is multiplied by). Keyed by slice
#: name; a slice missing here, or of another width, raises (the page would drift).
COMPONENTS: dict[str, list[tuple[str, str, str]]] = {
    "position": [(f"p_n {c}", "m", "2^-10") for c in "NED"],
    "velocity": [(f"v_n {c}, ground velocity", "m/s", "2^-6") for c in "NED"],
    "airspeed": [("V_a, airspeed", "m/s", "2^-6")],
    "aero_angles": [
        ("alpha, angle of attack", "rad", "1"),
        ("beta, sideslip", "rad", "1"),
    ],
    "attitude": [(f"R_b^n[{c}, 0], body x axis in NED", "-", "1") for c in "NED"]
    + [(f"R_b^n[{c}, 1], body y axis in NED", "-", "1") for c in "NED"],
    "rates": [(f"w_nb^b {c}, body rate", "rad/s", "1") for c in ("p", "q", "r")],
    "agl": [("height above the ground (or roof) below", "m", "2^-8")],
    "waypoint_error": [(f"p_wp - p_n, {c}", "m", "2^-10") for c in "NED"],
    "waypoint_progress": [
        ("current waypoint index / W", "-", "1"),
        ("1 if the current waypoint is the final one", "-", "1"),
    ],
    "obstacle_rel": [(f"p_o - p_n, {c}", "m", "2^-8") for c in "NED"]
    + [(f"p_o_dot - v_n, {c}", "m/s", "2^-6") for c in "NED"],
    "obstacle_flags": [("valid", "-", "1"), ("is_uav", "-", "1"), ("in_box", "-", "1")],
    "neighbour_rel": [(f"p_j - p_n, {c}", "m", "2^-8") for c in "NED"]
    + [(f"v_j - v_n, {c}", "m/s", "2^-6") for c in "NED"],
    "neighbour_mask": [("1 where the neighbour is present", "-", "1")],
    "wind": [(f"wind (mean + gust), {c}", "m/s", "2^-4") for c in "NED"],
    "baseline_attitude": [(f"rotation vector of q_wr, {c}", "rad", "1") for c in "xyz"],
    "baseline_rate": [
        (f"w_nr^r {c}, baseline reference rate", "rad/s", "1") for c in "xyz"
    ],
    "baseline_speed": [("V_d, baseline desired airspeed", "m/s", "2^-6")],
    "activity": [],  # one per layer, named by generate(): see _components
    "time": [("t / time_limit", "-", "1")],
    "onboard_state": [(f"x: p_n {c}", "m", "2^-10") for c in "NED"]
    + [(f"x: v_b {c}, body velocity", "m/s", "2^-6") for c in "uvw"]
    + [(f"x: q_nb {c}", "-", "1") for c in ("eta", "eps_1", "eps_2", "eps_3")]
    + [(f"x: w_nb^b {c}", "rad/s", "1") for c in "pqr"],
    "onboard_air": [(f"vr_n {c}, air-relative velocity", "m/s", "2^-6") for c in "NED"]
    + [(f"x_w^n {c}, wind-frame x axis", "-", "1") for c in "NED"],
    "onboard_obstacles": [(f"p_o_n {c}", "m", "2^-10") for c in "NED"]
    + [(f"p_o_dot_n {c}", "m/s", "2^-6") for c in "NED"]
    + [
        ("obstacle id", "-", "1"),
        ("is_uav", "-", "1"),
        ("valid", "-", "1"),
        ("in_box", "-", "1"),
        ("roof D", "m", "2^-10"),
    ],
    "onboard_ground": [(f"p_g_n {c}, ground point", "m", "2^-10") for c in "NED"]
    + [(f"p_g_dot_n {c}", "m/s", "2^-6") for c in "NED"],
    "flight_plan": [(f"waypoint {c}", "m", "2^-10") for c in "NED"]
    + [("switch radius (0: padding)", "m", "2^-10")],
    "controls": [
        ("delta_e, elevator", "rad", "1"),
        ("delta_a, aileron", "rad", "1"),
        ("delta_r, rudder", "rad", "1"),
        ("delta_t, throttle", "-", "1"),
    ],
}

#: 1-D slices whose entries all mean the same thing, one per neighbour.
_REPEATED = frozenset({"neighbour_mask"})

#: What an obstacle candidate slot k holds, by range of k (see ``_candidate``).
_CANDIDATE_KINDS = ("building", "latched building", "UAV")

#: The meaning of each reward term (keyed by ``REWARD_TERMS``).
REWARD_TEXT: dict[str, str] = {
    "progress": "metres of progress toward the waypoint current at the step start, "
    "/ 100",
    "waypoint": "1 on the step an intermediate waypoint is switched",
    "arrival": "1 on the step the final waypoint is reached (termination)",
    "collision": "1 on the step the UAV crashes: ground, building, UAV or envelope "
    "(termination)",
    "clearance": "seconds inside the wall-clearance, AGL and UAV-separation margins, "
    "weighted by depth: the sum over substeps of dt max(0, 1 - d / margin)",
    "effort": "squared norm of the normalised action",
    "alive": "1 per step (a time cost when its weight is negative)",
}

#: What ``infos[agent]`` holds after a step (``UavSubsumeParallelEnv.step``).
INFO_TEXT: tuple[tuple[str, str], ...] = (
    ("t", "simulation time [s]"),
    ("events", "`crashed`, `collision` (a crash name), `arrived`, `waypoint_switched`"),
    ("activity", "`{layer: bool}`, task activity of the last substep"),
    ("reward_terms", "`{term: float}`, the unweighted reward terms"),
    ("wp_index", "index of the current waypoint"),
    ("clipped", "action entries clipped into the Box this step"),
    ("clipped_total", "the same, summed over the episode"),
)


@dataclass
class ModeInfo:
    """One action mode of a scenario, read from a real env."""

    mode: str
    observation_space: Any
    action_space: Any
    layout: Any
    layers: tuple[str, ...]


@dataclass
class EnvInfo:
    """Everything a page shows, read from the scenario and its envs."""

    name: str
    scenario: Any
    default: Any  # Scenario() defaults, for the arguments table
    modes: dict[str, ModeInfo]
    state_space: Any
    agents: tuple[str, ...]
    gym_ids: list[tuple[str, dict[str, Any]]]
    world: Any
    flyability: Any
    starts: Any
    headings: Any
    waypoints: Any
    radii: Any
    n_candidates: int
    delta_max: float
    factory_params: list[inspect.Parameter]
    metadata_name: str

    @property
    def main(self) -> ModeInfo:
        """The scenario's own action mode."""
        return self.modes[self.scenario.action_mode]


# --------------------------------------------------------------------- reading


def _factory_params(name: str) -> list[inspect.Parameter]:
    """Keyword arguments of a registered factory beyond the Scenario fields."""
    from uav_subsume_env.envs import scenario as scmod

    entry = scmod._REGISTRY.get(name)  # the registry holds Scenarios or factories
    if entry is None or isinstance(entry, scmod.Scenario):
        return []
    fields = {f.name for f in dataclasses.fields(scmod.Scenario)}
    out = []
    for p in inspect.signature(entry).parameters.values():
        if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        if p.name in fields and p.default is inspect.Parameter.empty:
            continue
        out.append(p)
    return out


@functools.cache
def read_env(name: str) -> EnvInfo:
    """Build ``name`` in every action mode and read what its page shows (cached:
    the registry's scenarios do not change within a build)."""
    from uav_subsume_env.envs import GYM_IDS, Scenario, make_scenario
    from uav_subsume_env.envs.parallel import UavSubsumeParallelEnv

    sc = make_scenario(name)
    modes: dict[str, ModeInfo] = {}
    main_env = None
    for mode in MODES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # flyability (trap): shown on the page
            env = UavSubsumeParallelEnv(sc.replace(action_mode=mode))
        a = env.possible_agents[0]
        modes[mode] = ModeInfo(
            mode, env.observation_space(a), env.action_space(a), env.layout,
            tuple(env.layers),
        )  # fmt: skip
        if mode == sc.action_mode:
            main_env = env
    assert main_env is not None
    eng = main_env.engine
    return EnvInfo(
        name=name,
        scenario=sc,
        default=Scenario(),
        modes=modes,
        state_space=main_env.state_space,
        agents=tuple(main_env.possible_agents),
        gym_ids=[(i, kw) for i, kw in GYM_IDS.items() if kw.get("scenario") == name],
        world=eng.world,
        flyability=eng.flyability,
        starts=eng.starts_n,
        headings=eng.start_headings,
        waypoints=eng.waypoints,
        radii=eng.switch_radii,
        n_candidates=int(eng.sim.n_candidates),
        delta_max=float(eng.airframe.delta_max),
        factory_params=_factory_params(name),
        metadata_name=main_env.metadata["name"],
    )


# --------------------------------------------------------------- observation


def _candidate(k: int, info_detect_k: int) -> str:
    if k < info_detect_k:
        return _CANDIDATE_KINDS[0]
    if k == info_detect_k:
        return _CANDIDATE_KINDS[1]
    return _CANDIDATE_KINDS[2]


def _components(name: str, width: int, layers: tuple[str, ...]):
    if name == "activity":
        comps = [(f"`{layer}` layer active", "-", "1") for layer in layers]
    else:
        if name not in COMPONENTS:
            raise KeyError(
                f"observation slice {name!r} has no entry names in docs/env_pages.py "
                "COMPONENTS: add them"
            )
        comps = COMPONENTS[name]
        if name in _REPEATED:
            comps = comps * width
    if len(comps) != width:
        raise ValueError(
            f"observation slice {name!r} has {width} entries per row in the code but "
            f"{len(comps)} in docs/env_pages.py COMPONENTS: update them"
        )
    return comps


def observation_rows(
    layout: Any, layers: tuple[str, ...], detect_k: int
) -> list[tuple[int, str, str, str, str]]:
    """One row per observation entry: ``(index, slice[i], meaning, unit, scale)``."""
    rows = []
    for f in layout.fields:
        sl = layout.slices[f.name]
        width = f.shape[-1] if f.shape else 1
        comps = _components(f.name, width, layers)
        for j in range(f.size):
            idx = np.unravel_index(j, f.shape)
            label, unit, scale = comps[int(idx[-1])]
            if len(f.shape) > 1:
                k = int(idx[0])
                where = f"[{k}, {int(idx[-1])}]"
                if f.name.startswith(("obstacle", "onboard_obstacles")):
                    label = f"candidate {k} ({_candidate(k, detect_k)}): {label}"
                elif f.name.startswith("neighbour"):
                    label = f"neighbour {k}: {label}"
                elif f.name == "flight_plan":
                    label = f"waypoint {k}: {label}"
            else:
                where = f"[{j}]" if f.size > 1 else ""
                if f.name == "neighbour_mask":
                    label = f"neighbour {j}: {label}"
            rows.append((sl.start + j, f"{f.name}{where}", label, unit, scale))
    return rows


# --------------------------------------------------------------------- format


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isinf(v):
            return "inf"
        return f"{v:.6g}"
    if isinstance(v, tuple | list):
        return "(" + ", ".join(_fmt(x) for x in v) + (",)" if len(v) == 1 else ")")
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return type(v).__name__ + "(...)"
    return repr(v)


def _code(v: Any, limit: int = 60) -> str:
    s = _fmt(v) if not isinstance(v, str) else repr(v)
    if isinstance(v, dict):
        s = "{" + ", ".join(f"{k!r}: {_fmt(x)}" for k, x in v.items()) + "}"
    if len(s) > limit:
        s = s[: limit - 3] + "..."
    return f"`{s.replace('|', '¦')}`"


def _box(space: Any) -> str:
    lo, hi = space.low, space.high
    if np.all(lo == lo.flat[0]) and np.all(hi == hi.flat[0]):
        bounds = f"{_num(lo.flat[0])}, {_num(hi.flat[0])}"
    else:
        bounds = f"{[_num(x) for x in lo]}, {[_num(x) for x in hi]}".replace("'", "")
    return f"Box({bounds}, {space.shape}, {space.dtype})"


def _num(x: float) -> str:
    x = float(x)
    if math.isinf(x):
        return "-inf" if x < 0 else "inf"
    return f"{x:.4g}"


def _cell(s: str) -> str:
    return s.replace("|", "\\|")


def _attribute_docs() -> dict[str, str]:
    """``Scenario`` field -> its line from the ``Attributes:`` of the docstring."""
    from uav_subsume_env.envs.scenario import Scenario

    doc = inspect.cleandoc(Scenario.__doc__ or "")
    body = doc.split("Attributes:", 1)[-1]
    out: dict[str, str] = {}
    cur = None
    for line in body.splitlines():
        m = re.match(r"^    (\w+): (.*)$", line)
        if m:
            cur = m.group(1)
            out[cur] = m.group(2).strip()
        elif cur and line.startswith("        "):
            out[cur] += " " + line.strip()
    return {k: _md(v) for k, v in out.items()}


def _md(text: str) -> str:
    """reST inline markup of a docstring line as Markdown (roles, double backticks)."""
    text = re.sub(r":\w+:`~[\w.]*?(\w+)`", r"`\1`", text)
    text = re.sub(r":\w+:`([^`]+)`", r"`\1`", text)
    return re.sub(r"``([^`]+)``", r"`\1`", text)


def _version_history() -> str:
    """The Version History section of the parallel env's docstring."""
    from uav_subsume_env.envs.parallel import UavSubsumeParallelEnv

    doc = inspect.cleandoc(UavSubsumeParallelEnv.__doc__ or "")
    return _md(doc.split("## Version History", 1)[-1].strip())


def _deg(rad: float) -> str:
    return f"{math.degrees(rad):.4g} deg"


# ---------------------------------------------------------------------- pages


def _header(info: EnvInfo) -> list[str]:
    sc, m = info.scenario, info.main
    n = len(info.agents)
    agents = (
        f"`{info.agents[0]}`"
        if n == 1
        else f"`{info.agents[0]}` ... `{info.agents[-1]}`"
    )
    others = ", ".join(
        f"`{mi.mode}`: `{_box(mi.action_space)}`"
        for mi in info.modes.values()
        if mi.mode != sc.action_mode
    )
    gym = (
        "; ".join(
            f'`gymnasium.make("{i}")`'
            + (f" (learner `uav_{kw['learner']}`)" if "learner" in kw else "")
            for i, kw in info.gym_ids
        )
        or "none registered"
    )
    rows = [
        (
            "Action Space",
            f"`{_box(m.action_space)}` (`{sc.action_mode}` mode; {others})",
        ),
        ("Observation Space", f"`{_box(m.observation_space)}`"),
        ("State Space", f"`{_box(info.state_space)}` (`env.state()`)"),
        ("Agents", f"{n}: {agents}"),
        ("Parallel API", "yes (AEC by conversion: `uav_subsume_env.env(...)`)"),
        (
            "Import",
            f"`import uav_subsume_env` or `from uav_subsume_env import "
            f"{info.metadata_name}`",
        ),
        ("PettingZoo", f'`uav_subsume_env.parallel_env(scenario="{info.name}")`'),
        ("Gymnasium", gym),
        (
            "Episode",
            f"{_fmt(sc.time_limit)} s = {sc.steps_limit} agent steps of "
            f"{_fmt(sc.agent_dt)} s ({sc.substeps} physics substeps of "
            f"{_fmt(sc.physics_dt)} s each); guidance every "
            f"{_fmt(sc.guidance_every * sc.physics_dt)} s",
        ),
        ("Render modes", "`rgb_array` (top view), `human`"),
    ]
    out = ["| | |", "|---|---|"]
    out += [f"| {k} | {_cell(v)} |" for k, v in rows]
    return out


def _map_lines(info: EnvInfo) -> list[str]:
    sc, w, fly = info.scenario, info.world, info.flyability
    lines = []
    if w.n_buildings:
        b = w.bounds()
        tops = np.asarray(w.tops)
        lines.append(
            f"* Map: layout `{sc.layout}`"
            + (f" ({_code(dict(sc.layout_kwargs))})" if sc.layout_kwargs else "")
            + f", {w.n_buildings} buildings over N {b[0, 0]:.0f} to {b[1, 0]:.0f} m, "
            f"E {b[0, 1]:.0f} to {b[1, 1]:.0f} m, "
            + (
                f"roofs all {tops.min():.0f} m"
                if tops.min() == tops.max()
                else f"roofs {tops.min():.0f} to {tops.max():.0f} m (median "
                f"{np.median(tops):.1f} m)"
            )
            + (", flat ground." if w.ground_field is None else ", a height field.")
        )
    else:
        lines.append(f"* Map: layout `{sc.layout}`, no buildings, flat ground.")
    lines.append(
        f"* Wind: mean {list(sc.mean_wind_n)} m/s (NED)"
        + (
            ", Dryden turbulence (MIL-F-8785C, the Simulink defaults)"
            if sc.turbulence
            else ", no turbulence"
        )
        + "."
    )
    lines.append(
        f"* Guidance: layers `{info.main.layers}` (lowest priority first), "
        f"V_d = {_fmt(sc.Vd)} m/s, h_safe = {_fmt(sc.h_safe)} m, "
        f"r_clear = {_fmt(sc.r_clear)} m, r_uav = {_fmt(sc.r_uav)} m"
        + (
            f", guidance overrides {_code(dict(sc.guidance_overrides), 120)}"
            if sc.guidance_overrides
            else ""
        )
        + "."
    )
    if fly.flyable:
        lines.append(
            f"* Flyability (`Scenario.flyability()`): flyable; turning diameter "
            f"{fly.turn_diameter:.0f} m, detection box {fly.box_length:.0f} m."
        )
    else:
        more = f" (and {len(fly.reasons) - 1} more)" if len(fly.reasons) > 1 else ""
        lines.append(
            f"* Flyability (`Scenario.flyability()`): **not flyable**, the env warns "
            f"at construction: {fly.reasons[0]}{more}."
        )
    return lines


def _observation(info: EnvInfo) -> list[str]:
    sc, m = info.scenario, info.main
    lay = m.layout
    K, M = info.n_candidates, sc.n_neighbours
    W = info.waypoints.shape[1]
    L = len(m.layers)
    D = int(m.observation_space.shape[0])
    others = ", ".join(
        f"{int(mi.observation_space.shape[0])} in the `{mi.mode}` mode"
        for mi in info.modes.values()
        if mi.mode != sc.action_mode
    )
    k_uav = K - sc.detect_k - 1
    out = [
        f"`{_box(m.observation_space)}`, one flat vector of named slices "
        f"(`env.layout`, an `ObservationLayout`). Every entry is a physical quantity "
        f'times a power of two, so that the scaling is exact (`obs_dtype="float64"` '
        f"gives the onboard slices bit for bit). `env.layout.get(obs, name)` returns a "
        f"slice reshaped and divided by its slice scale: in SI units where that scale "
        f'is not 1; the slices whose entries carry scales of their own ("entries: '
        f'..." below) come back as stored.',
        "",
        f"Here K = {K} obstacle candidates, in slots: {sc.detect_k} buildings from "
        f"the detection box, closest first (`detect_k`); 1 for the building the "
        f"collision layer has latched, once it is no longer among them; {k_uav} "
        f"other UAVs, nearest first (`min(uav_k, U - 1)`). M = {M} neighbours "
        f"(`n_neighbours`), W = {W} "
        f"waypoint{'s' if W > 1 else ''}, L = {L} layers `{m.layers}`: D = {D} "
        f"entries. The layer list, and so D, depends on the action mode ({others}: "
        f"no residual slot).",
        "",
        "The first group (features) is meant for learning: own state, attitude as "
        "the first two columns of R_b^n (continuous, no quaternion sign jump), the "
        "obstacles and neighbours relative to the UAV, the wind, the baseline's "
        "reference and the task activity. The `onboard` group is what the flight "
        "computer holds (INS state with quaternion, air data, absolute obstacle "
        "returns with ids, ground point, flight plan, last controls): the baseline "
        "policy runs its own guidance, governor and autopilot from it.",
        "",
        "| slice | index | shape | scale | unit | group | content |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in lay.fields:
        s = lay.slices[f.name]
        sc_txt = "1" if f.scale == 1.0 else f"2^{int(np.log2(f.scale))}"
        width = f.shape[-1] if f.shape else 1
        scales = list(dict.fromkeys(c[2] for c in _components(f.name, width, m.layers)))
        if f.scale == 1.0 and scales != ["1"]:
            sc_txt = "1 (entries: " + ", ".join(scales) + ")"
        out.append(
            f"| `{f.name}` | {s.start}:{s.stop} | {f.shape} | {sc_txt} | {f.unit} | "
            f"{f.group} | {_cell(f.description)} |"
        )
    rows = observation_rows(lay, m.layers, sc.detect_k)
    out += [
        "",
        f'??? info "All {D} entries"',
        "",
        "    <!-- observation-entries: begin -->",
        "",
        "    | index | entry | meaning | unit | scale |",
        "    |---|---|---|---|---|",
    ]
    out += [f"    | {i} | `{e}` | {_cell(t)} | {u} | {s} |" for i, e, t, u, s in rows]
    out += ["", "    <!-- observation-entries: end -->"]
    return out


def _actions(info: EnvInfo) -> list[str]:
    sc = info.scenario
    slots = [x for x in info.modes["residual"].layers if x.startswith("residual")]
    res = info.modes["residual"].action_space
    ang = sc.residual_max_angle
    gc = sc.guidance_config
    out = [
        "`Box(float32)`, chosen by `action_mode`. Finite values outside the Box are "
        'clipped (counted in `infos[agent]["clipped"]`); a non-finite value is an '
        "error.",
        "",
        f"**`residual`** (the default): `{_box(res)}`. One bounded rotation vector per "
        f"residual slot of the layer list ({', '.join(f'`{s}`' for s in slots)}), "
        f"expressed in the frame left by the layers below the slot and inserted at "
        f"its place in the product of eq. 18, its norm clipped to "
        f"`residual_max_angle` = {_fmt(ang)} rad ({_deg(ang)})"
        + (
            f", and to `residual_detect_angle` = {_deg(gc.residual_detect_angle)} "
            "while a safety layer above the slot detects a threat"
            if gc.residual_detect_limit
            else ""
        )
        + ". **A zero action is exactly the baseline**, bit for bit.",
        "",
        "| index | meaning | range | physical value | unit |",
        "|---|---|---|---|---|",
    ]
    for r, slot in enumerate(slots):
        for c, axis in enumerate("xyz"):
            out.append(
                f"| {3 * r + c} | `{slot}` rotation vector, {axis} | [-1, 1] | "
                f"a x {_fmt(ang)} | rad |"
            )
    if sc.residual_speed:
        out.append(
            f"| {3 * len(slots)} | airspeed offset added to V_d | [-1, 1] | "
            f"a x {_fmt(sc.speed_offset_max)} | m/s |"
        )
    else:
        out += [
            "",
            f"With `residual_speed=True` one more entry, index {3 * len(slots)}, "
            f"adds `a x {_fmt(sc.speed_offset_max)}` m/s (`speed_offset_max`) to V_d"
            + (
                "; the command is capped at V_d while a safety layer above the slot "
                "is active or detects a threat."
                if gc.speed_subsumption
                else "."
            ),
        ]
    g = info.modes["guidance"].action_space
    out += [
        "",
        f"**`guidance`**: `{_box(g)}`, the desired attitude and speed given to the "
        "autopilot directly (guidance and governor bypassed; the baseline's own "
        "command is in the observation, `baseline_attitude`, `baseline_rate`).",
        "",
        "| index | meaning | range | physical value | unit |",
        "|---|---|---|---|---|",
    ]
    for c, axis in enumerate("xyz"):
        out.append(
            f"| {c} | rotation vector r of q_nd = q_nw (x) exp(r) relative to the wind "
            f"frame at the step start, {axis} | [-1, 1] | "
            f"a x {_fmt(sc.guidance_max_angle)} | rad |"
        )
    for c, axis in enumerate("xyz"):
        out.append(
            f"| {3 + c} | rate feed-forward of q_nd in d (q_nd propagated with it), "
            f"{axis} | [-1, 1] | a x {_fmt(sc.guidance_max_rate)} | rad/s |"
        )
    out.append(
        f"| 6 | airspeed offset added to V_d | [-1, 1] | "
        f"a x {_fmt(sc.speed_offset_max)} | m/s |"
    )
    s = info.modes["surfaces"].action_space
    names = [
        "delta_e, elevator",
        "delta_a, aileron",
        "delta_r, rudder",
        "delta_t, throttle",
    ]
    out += [
        "",
        f"**`surfaces`**: `{_box(s)}`, the control surfaces and throttle in physical "
        f"units (autopilot bypassed; surface limit `delta_max` = "
        f"{_fmt(info.delta_max)} rad, {_deg(info.delta_max)}).",
        "",
        "| index | meaning | range | unit |",
        "|---|---|---|---|",
    ]
    for k, nm in enumerate(names):
        out.append(
            f"| {k} | {nm} | [{_num(s.low[k])}, {_num(s.high[k])}] | "
            f"{'-' if k == 3 else 'rad'} |"
        )
    return out


def _rewards(info: EnvInfo) -> list[str]:
    from uav_subsume_env.envs.observation import REWARD_TERMS

    r = info.scenario.rewards
    missing = [t for t in REWARD_TERMS if t not in REWARD_TEXT]
    if missing:
        raise KeyError(f"reward terms {missing} have no text in docs/env_pages.py")
    out = [
        "Per agent and step, `reward = sum_k w_k term_k` with the weights of "
        "`Scenario.rewards` (a `RewardConfig`; override with "
        "`parallel_env(..., rewards={...})`). The unweighted terms are in "
        '`infos[agent]["reward_terms"]`.',
        "",
        "| term | weight | meaning |",
        "|---|---|---|",
    ]
    out += [
        f"| `{t}` | {_fmt(float(getattr(r, t)))} | {REWARD_TEXT[t]} |"
        for t in REWARD_TERMS
    ]
    out += [
        "",
        f"Margins of the `clearance` term: building wall {_fmt(r.clearance_margin)} m "
        f"(`clearance_margin`), AGL {_fmt(r.agl_margin)} m (`agl_margin`), UAV "
        f"separation {_fmt(r.separation_margin)} m (`separation_margin`).",
    ]
    return out


def _starts(info: EnvInfo) -> list[str]:
    sc = info.scenario
    jp, jh, jpsi = sc.start_jitter
    how = (
        "the scenario's `starts`"
        if sc.starts is not None
        else "the `lattice_west` pattern (columns of 10 UAVs 120 m apart along N, "
        "columns 150 m apart, 400 m west of the map, altitudes alternating "
        "100 and 130 m)"
    )
    wps = (
        "shared by all UAVs (`waypoints`)"
        if sc.waypoints is not None
        else "one per UAV, 500 m east of the map at the UAV's own north and altitude"
    )
    out = [
        f"Each UAV starts from {how}, flying at its heading through the air in "
        f"trimmed level flight at V_d = {_fmt(sc.Vd)} m/s (the ground velocity is the "
        f"air velocity plus the mean wind). Turbulence starts stationary.",
        "",
    ]
    if jp or jh or jpsi:
        out.append(
            f"Start jitter (`start_jitter`), uniform and drawn per UAV at each reset: "
            f"+-{_fmt(jp)} m in N and E, +-{_fmt(jh)} m in altitude, "
            f"+-{_deg(jpsi)} in heading."
        )
    else:
        out.append(
            "No start jitter (`start_jitter = (0, 0, 0)`): the seed drives the "
            "turbulence only."
        )
    out += [
        "",
        "Randomness: `reset(seed=s)` makes the env's `SeedSequence(s)`; each reset "
        "spawns one turbulence stream per UAV and one jitter stream from it, so an "
        "episode is the same in the PettingZoo env, the vector env and the "
        "evaluation harness.",
        "",
        f"Waypoints are {wps}; intermediate ones switch within `R_sw`, the final one "
        f"is the arrival (`R_sw_final`). Switch radii here: "
        f"{', '.join(f'{x:.0f} m' for x in info.radii)}.",
        "",
        "| agent | start N, E, D [m] | heading | waypoints N, E, D [m] |",
        "|---|---|---|---|",
    ]
    for u, a in enumerate(info.agents):
        p = info.starts[u]
        wp = "; ".join(
            f"({x[0]:.0f}, {x[1]:.0f}, {x[2]:.0f})" for x in info.waypoints[u]
        )
        out.append(
            f"| `{a}` | ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) | "
            f"{_deg(float(info.headings[u]))} | {wp} |"
        )
    return out


def _episode_end(info: EnvInfo) -> list[str]:
    from uav_subsume_env.envs.core import CRASH_NAMES, ENVELOPE_V_MAX, ENVELOPE_W_MAX

    sc = info.scenario
    crashes = ", ".join(f"`{v}`" for k, v in sorted(CRASH_NAMES.items()) if k)
    cap = (
        "" if sc.max_cycles is None else f" (capped by `max_cycles` = {sc.max_cycles})"
    )
    return [
        "**Termination** (per agent): the UAV crashes, or reaches its final "
        f"waypoint (within {info.radii[-1]:.0f} m). Crash reasons "
        f'(`infos[agent]["events"]["collision"]`): {crashes}: the ground, a '
        f"building wall, another UAV closer than 2 `r_uav_collision` = "
        f"{_fmt(2 * sc.r_uav_collision)} m (centres), or leaving the flight envelope "
        f"(a non-finite state, ground speed above {_fmt(ENVELOPE_V_MAX)} m/s or body "
        f"rate above {_fmt(ENVELOPE_W_MAX)} rad/s). A finished UAV is frozen and "
        "removed from the others' obstacle lists.",
        "",
        f"**Truncation**: every live agent at `time_limit` = {_fmt(sc.time_limit)} s, "
        f"i.e. after {sc.steps_limit} agent steps{cap}.",
        "",
        "Finished agents leave `env.agents`; the episode is over when it is empty. In "
        "the SB3 vector env a finished UAV reports `done` once, then zeros until its "
        'env resets ("black death"; `respawn=True` restarts it alone). The '
        "Gymnasium view ends when the learner terminates or is truncated.",
        "",
        "`infos[agent]` after a step:",
        "",
        "| key | content |",
        "|---|---|",
    ] + [f"| `{k}` | {v} |" for k, v in INFO_TEXT]


def _arguments(info: EnvInfo) -> list[str]:
    sc, d = info.scenario, info.default
    docs = _attribute_docs()
    out = [
        f'`uav_subsume_env.parallel_env(scenario="{info.name}", render_mode=None, '
        "**overrides)`: every `Scenario` field can be overridden by keyword "
        "(`Scenario.replace`; an unknown name is an error). Values of this scenario; "
        "bold where they differ from the `Scenario()` default.",
        "",
    ]
    if info.factory_params:
        out += [
            "Arguments of this scenario's factory (besides the fields):",
            "",
            "| argument | default |",
            "|---|---|",
        ]
        out += [f"| `{p.name}` | {_code(p.default)} |" for p in info.factory_params]
        out.append("")
    out += ["| field | value | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(sc):
        v, dv = getattr(sc, f.name), getattr(d, f.name)
        same = _fmt(v) == _fmt(dv) if not isinstance(v, dict) else v == dv
        val = _code(v)
        if f.name == "rewards":
            same = v == dv
            val = (
                "`RewardConfig()`: the weights above"
                if same
                else "`RewardConfig("
                + ", ".join(
                    f"{x.name}={_fmt(getattr(v, x.name))}"
                    for x in dataclasses.fields(v)
                    if getattr(v, x.name) != getattr(dv, x.name)
                )
                + ")`"
            )
        if not same:
            val = f"**{val}**"
        if f.name not in docs:
            raise KeyError(
                f"Scenario.{f.name} is not in the Attributes of its docstring"
            )
        out.append(f"| `{f.name}` | {val} | {_cell(docs[f.name])} |")
    return out


#: The scenario figures (``scripts/docs_figures.sh``), relative to ``docs/``.
FIGURES = Path(__file__).resolve().parent / "figures" / "scenarios"


def _figure(info: EnvInfo) -> list[str]:
    """The top view of seed 0, when ``scripts/docs_figures.sh`` has drawn one."""
    name = f"{info.name}_seed0_top_view.png"
    if not (FIGURES / name).is_file():
        return []
    return [
        "",
        f"![Top view of seed 0 of {info.name}](../figures/scenarios/{name})",
        "",
        f"*Seed 0 flown by the baseline, drawn by `uav-subsume render --scenario "
        f"{info.name} --seed 0` (all of them: `bash scripts/docs_figures.sh`): "
        "buildings labelled with their roof altitude, starts as dots, waypoints as "
        "circles, final positions as triangles, crashes as crosses.*",
    ]


def render_page(info: EnvInfo) -> str:
    """The Markdown page of one scenario."""
    prose = PROSE.get(
        info.name,
        {
            "summary": f"The registered scenario `{info.name}`.",
            "description": "A scenario registered with `register_scenario`; its "
            "configuration is below.",
        },
    )
    out = [
        f"# {info.name}",
        "",
        f"{prose['summary']}",
        "",
    ]
    out += _header(info)
    out += ["", "## Description", "", prose["description"].rstrip(), ""]
    out += _map_lines(info)
    out += _figure(info)
    out += ["", "## Observation Space", ""] + _observation(info)
    out += ["", "## Action Space", ""] + _actions(info)
    out += ["", "## Rewards", ""] + _rewards(info)
    out += ["", "## Starting State", ""] + _starts(info)
    out += ["", "## Episode End", ""] + _episode_end(info)
    out += ["", "## Arguments", ""] + _arguments(info)
    out += [
        "",
        "## Version History",
        "",
        f"The PettingZoo name is `{info.metadata_name}` and the Gymnasium ids end in "
        "`-v0`; a change to the dynamics, observations, rewards or the baseline's "
        "behaviour bumps both.",
        "",
        _version_history(),
        "",
        "---",
        "",
        "*Generated from the code by `docs/env_pages.py` at build time.*",
        "",
    ]
    return "\n".join(out)


def render_index(infos: list[EnvInfo]) -> str:
    """The overview page of all scenarios."""
    out = [
        "# Environments",
        "",
        "Every scenario is one configuration (`Scenario`) of the same env: a "
        "PettingZoo `ParallelEnv` whose agents `uav_0`, `uav_1`, ... are fixed-wing "
        "UAVs (a Set B Aerosonde: 6-DOF, RK4 at 100 Hz) flying through a city in mean "
        "wind plus Dryden turbulence, under the paper's subsumption guidance. Agents "
        "act at 10 Hz; what an action means is chosen by `action_mode`:",
        "",
        "* `residual` (default): one bounded rotation per residual slot, inserted "
        "into the guidance's product of rotations; zero is exactly the baseline, and "
        "the safety layers above the slot still win.",
        "* `guidance`: the desired attitude (relative to the wind frame), its rate and "
        "the airspeed, handed to the autopilot.",
        "* `surfaces`: elevator, aileron, rudder and throttle.",
        "",
        "```python",
        "import numpy as np",
        "import uav_subsume_env",
        "",
        'env = uav_subsume_env.parallel_env(scenario="paper")',
        "obs, infos = env.reset(seed=0)",
        "while env.agents:",
        "    actions = {a: np.zeros(env.action_space(a).shape, np.float32) "
        "for a in env.agents}",
        "    obs, rewards, terminations, truncations, infos = env.step(actions)",
        "```",
        "",
        'Any field can be overridden by keyword (`parallel_env("city", n_uavs=20, '
        "turbulence=False)`); register new scenarios with `register_scenario` or "
        "build one from a GeoJSON file ([Add a city](../how-to/add-city.md)). The "
        "single-agent Gymnasium ids fly one learner among UAVs flown by the baseline.",
        "",
        "| scenario | agents | observation | action (residual) | episode | map | "
        "Gymnasium id |",
        "|---|---|---|---|---|---|---|",
    ]
    for info in infos:
        sc, m = info.scenario, info.main
        gid = ", ".join(f"`{i}`" for i, _ in info.gym_ids) or "-"
        out.append(
            f"| [`{info.name}`]({info.name}.md) | {len(info.agents)} | "
            f"{int(m.observation_space.shape[0])} | "
            f"{int(info.modes['residual'].action_space.shape[0])} | "
            f"{_fmt(sc.time_limit)} s | {info.world.n_buildings} buildings | {gid} |"
        )
    out += [""]
    for info in infos:
        prose = PROSE.get(info.name, {"summary": f"`{info.name}`"})
        out.append(f"* [`{info.name}`]({info.name}.md): {prose['summary']}")
    out += ["", "*Generated from the code by `docs/env_pages.py` at build time.*", ""]
    return "\n".join(out)


def generate() -> dict[str, str]:
    """``{path under docs/: Markdown}`` for ``envs/index.md`` and one page per
    registered scenario."""
    from uav_subsume_env.envs import list_scenarios

    infos = [read_env(name) for name in list_scenarios()]
    pages = {f"envs/{i.name}.md": render_page(i) for i in infos}
    pages["envs/index.md"] = render_index(infos)
    return pages


def main(argv: list[str] | None = None) -> None:
    """Write the pages to ``--out`` (default ``site/_env_pages``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="site/_env_pages", help="output folder")
    args = ap.parse_args(argv)
    out = Path(args.out)
    for rel, text in generate().items():
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        print(path)


if __name__ == "__main__":
    main()
