"""Registered (user) guidance layers (issue 16): registration errors, the composer's
handling (exact pass-through, fractional activity, NaN), the subsumption property
above and below, the example layers in closed loop, every front-end, save / load."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import user_layer_defs as defs
from helpers_guidance import forced_state, make_input, run_compose, x_axis

from uav_subsume_env.guidance import (
    PAPER_LAYERS,
    GuidanceConfig,
    SubsumptionGuidance,
    get_layer,
    register_layer,
    validate_layers,
)
from uav_subsume_env.guidance.layers import (
    LayerView,
    ensure_registered,
    layer_definitions,
    probe_view,
)
from uav_subsume_env.rotations import quat_conjugate, quat_multiply, quat_to_rotvec

CFG = GuidanceConfig()
WP = [[0, 3200, -100.0], [0, 6500, -1000.0]]


# ------------------------------------------------------------------ registration


def _alloc(view, params, state, q_out, w_out):
    x = np.zeros(3)  # noqa: F841 - allocates: not allowed in a kernel
    return 1.0


def _returns_array(view, params, state, q_out, w_out):
    return q_out


def _too_active(view, params, state, q_out, w_out):
    q_out[0], q_out[1], q_out[2], q_out[3] = 1.0, 0.0, 0.0, 0.0
    return 2.0


def _out_of_range(view, params, state, q_out, w_out):
    q_out[4] = 1.0
    return 1.0


def _not_unit(view, params, state, q_out, w_out):
    q_out[0], q_out[1], q_out[2], q_out[3] = 2.0, 0.0, 0.0, 0.0
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0


def _unknown_field(view, params, state, q_out, w_out):
    return view.altitude


@pytest.mark.parametrize(
    "fn, match",
    [
        (_alloc, "does not compile"),
        (_returns_array, "does not compile"),
        (_unknown_field, "does not compile"),
        (_too_active, "returned activity 2.0"),
        (_out_of_range, "indexes out of range"),
        (_not_unit, "not a unit quaternion"),
    ],
)
def test_bad_layer_functions_get_one_line_errors(fn, match):
    with pytest.raises(ValueError, match=match) as e:
        register_layer("bad_layer", fn)
    assert "\n" not in str(e.value)
    assert "bad_layer" in str(e.value)
    with pytest.raises(ValueError, match="not registered"):
        get_layer("bad_layer")


@pytest.mark.parametrize(
    "name, kw, match",
    [
        ("collision", {}, "built-in"),
        ("residual_x", {}, "built-in"),
        ("2fast", {}, "identifier"),
        ("point_ne", {}, "already registered"),
        ("ok_name", {"state_size": -1}, "state_size"),
        ("ok_name", {"params": {"r": math.nan}}, "finite"),
    ],
)
def test_bad_registrations(name, kw, match):
    with pytest.raises(ValueError, match=match):
        register_layer(name, defs.point_north_east, **kw)


def test_unregistered_layer_is_named_in_the_error():
    with pytest.raises(ValueError, match="'no_such_layer'.*not registered"):
        validate_layers(("waypoint", "no_such_layer"))
    with pytest.raises(ValueError, match="no parameter 'radius'"):
        get_layer("half_yaw").params({"radius": 3.0})


def _fresh_python(code: str) -> str:
    """stdout of ``code`` run by a fresh interpreter with tests/guidance on the path
    (none of this process's registrations)."""
    code = "import sys; sys.path.insert(0, 'tests/guidance');" + code
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    return out.stdout


def test_definitions_register_in_a_fresh_process():
    d = layer_definitions(["half_yaw"])
    assert d[0]["module"] == "user_layer_defs" and d[0]["function"] == "half_yaw"
    ensure_registered(d)  # registered here already: a no-op
    out = _fresh_python(
        "from uav_subsume_env.guidance.layers import ensure_registered, get_layer;"
        f"ensure_registered({d!r});"
        "print(get_layer('half_yaw').param_names)"
    )
    assert "('angle', 'activity')" in out


# ------------------------------------------------------------------ the composer


def _inputs(n=6, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform([-500, -500, -300], [500, 500, -50], (n, 3))
    v = rng.normal(0, 1, (n, 3)) * [20, 20, 3] + [0, 30, 0]
    return make_input(p, v, wind_n=[5.0, -3.0, 0.0])


def test_inactive_user_layer_is_exactly_the_identity():
    inp = _inputs()
    layers = ("waypoint", "idle", "collision", "ground", "wind")
    st0 = forced_state(6, PAPER_LAYERS, CFG, WP)
    st1 = forced_state(6, layers, CFG, WP)
    a, _ = run_compose(PAPER_LAYERS, inp, st0)
    b, _ = run_compose(layers, inp, st1)
    assert not b.activity[:, 1].any()
    assert np.array_equal(a.q_nd, b.q_nd) and np.array_equal(a.w_nd_d, b.w_nd_d)
    assert np.array_equal(b.q_layers[:, 1], np.tile([1.0, 0, 0, 0], (6, 1)))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("below", [("waypoint",), ("waypoint", "half_yaw")])
def test_active_user_layer_wins_over_the_layers_below(seed, below):
    """The subsumption property (Lemma 3's argument): once the higher layer is
    active the final direction is its own, whatever the waypoint below asks."""
    inp = _inputs(seed=seed)
    rng = np.random.default_rng(100 + seed)
    d = np.asarray(defs.TARGET) / np.linalg.norm(defs.TARGET)
    for _ in range(3):
        wps = rng.uniform(-3000, 3000, (6, 2, 3))
        layers = below + ("point_ne",)
        st = forced_state(6, layers, CFG, wps)
        res, _ = run_compose(layers, inp, st)
        assert res.activity[:, -1].all()
        assert np.allclose(x_axis(res.q_nd), d, atol=1e-12)


def test_fractional_activity_applies_that_fraction_of_the_rotation():
    inp = _inputs()
    st = forced_state(6, ("waypoint", "half_yaw"), CFG, WP)
    res, new = run_compose(("waypoint", "half_yaw"), inp, st)
    rel = quat_multiply(quat_conjugate(res.q_frames[:, 0]), res.q_frames[:, 1])
    assert np.allclose(quat_to_rotvec(rel), [[0, 0, 0.5 * 0.6]] * 6, atol=1e-12)
    assert np.allclose(res.w_layers[:, 1], [[0, 0, 0.5 * 0.2]] * 6, atol=1e-15)
    assert np.array_equal(new.user_state[:, 0, 0], np.ones(6))  # its memory


def test_layer_params_override_and_state_reset():
    cfg = GuidanceConfig(layer_params={"half_yaw": {"activity": 1.0}})
    g = SubsumptionGuidance(cfg, 6, layers=("waypoint", "half_yaw"), waypoints_n=WP)
    inp = _inputs()
    out = g(inp)
    rel = quat_multiply(quat_conjugate(out.q_frames[:, 0]), out.q_frames[:, 1])
    assert np.allclose(quat_to_rotvec(rel)[:, 2], 0.6, atol=1e-12)
    g(inp)
    assert np.array_equal(g.kstate.user_state[:, 0, 0], np.full(6, 2.0))
    assert np.allclose(g.kstate.user_t, 0.02)
    g.reset(np.arange(6) < 2)
    assert np.array_equal(g.kstate.user_state[:, 0, 0], [0, 0, 2, 2, 2, 2])
    with pytest.raises(ValueError, match="no parameter 'angel'"):
        SubsumptionGuidance(
            GuidanceConfig(layer_params={"half_yaw": {"angel": 1.0}}),
            2,
            layers=("waypoint", "half_yaw"),
        )


def test_nan_from_a_user_layer_is_inactive_never_nan():
    g = SubsumptionGuidance(CFG, 6, layers=("waypoint", "nan_layer"), waypoints_n=WP)
    inp = _inputs()
    first, second = g(inp), g(inp)
    assert first.activity[:, 1].all() and not second.activity[:, 1].any()
    assert np.all(np.isfinite(second.q_nd)) and np.all(np.isfinite(second.w_nd_d))


def test_probe_view_type_is_the_compiled_signature():
    layer = get_layer("point_ne")
    q, w = np.zeros(4), np.zeros(3)
    v = probe_view()
    assert isinstance(v, LayerView)
    assert layer.compiled(v, layer.params(), np.zeros(0), q, w) == 1.0
    assert np.isclose(np.linalg.norm(q), 1.0)


# ----------------------------------------------------------------- closed loop


def _line(layers, n_uavs=2, **kw):
    """Two UAVs flying east at 100 m over open ground through a 200 m no-fly zone
    centred 1.5 km ahead (its parameters override the example's)."""
    from uav_subsume_env.envs.scenario import Scenario

    kw = {"time_limit": 80.0, **kw}
    return Scenario(
        name="line", layout="empty", n_uavs=n_uavs,
        starts=[(30.0 * k, 0.0, -100.0) for k in range(n_uavs)],
        waypoints=[(0.0, 3000.0, -100.0)], layers=layers,
        guidance_overrides={"layer_params": {"nofly": {"east": 1500.0}}}, **kw,
    )  # fmt: skip


def _fly(sc, seeds=(0,)):
    from uav_subsume_env.evaluation.harness import evaluate

    return evaluate(
        sc, "baseline", episodes=len(seeds), seed=seeds[0], workers=1,
        progress=False, keep_records=True,
    )  # fmt: skip


def _register_scenario(name, sc):
    from uav_subsume_env.envs.scenario import register_scenario

    register_scenario(name, sc, overwrite=True)
    return name


def test_nofly_layer_keeps_the_zone_clear_and_can_fail_without_it():
    import uav_subsume_env.guidance.examples  # noqa: F401 - registers nofly

    with_layer = ("waypoint", "residual", "collision", "uav", "nofly", "ground", "wind")
    without = tuple(x for x in with_layer if x != "nofly")
    for layers, inside in ((with_layer, False), (without, True)):
        name = _register_scenario("test_line", _line(layers))
        res = _fly(name)
        r = res.records[0]
        d = np.hypot(r.p_n[..., 0], r.p_n[..., 1] - 1500.0)
        assert (d.min() < 200.0) == inside, d.min()
        assert r.arrived[-1].all()
        if not inside:
            assert r.activity[:, :, r.layers.index("nofly")].any()


def test_adversary_below_collision_causes_no_collision():
    """An adversarial layer below the safety layers (turning at the nearest UAV, or
    at a building) cannot cause a collision the baseline does not have."""
    from uav_subsume_env.envs.scenario import make_scenario

    # chase_building acts on the buildings the sensors hold, which the collision
    # layer above it detects: the rule keeps it off almost always (it is the rule
    # being tested); chase_uav flies, and takes the team elsewhere
    for layer, base in (("chase_uav", "paper"), ("chase_building", "city")):
        sc = make_scenario(base, time_limit=40.0)
        layers = ("waypoint", layer, "residual") + sc.resolved_layers[2:]
        paths = {}
        for name, lay in (("adv", layers), ("base", sc.resolved_layers)):
            res = _fly(_register_scenario(f"test_{name}", sc.replace(layers=lay)),
                       seeds=(0, 1))  # fmt: skip
            assert res.summary["uav_collision"]["k"] == 0, (layer, name)
            paths[name] = [r.p_n for r in res.records]
            if name == "adv" and layer == "chase_uav":  # it flew, off near threats
                act = np.concatenate([r.activity[..., 1].ravel() for r in res.records])
                assert act.mean() > 0.05, act.mean()
        if layer == "chase_uav":
            far = [np.abs(a - b).max() for a, b in zip(paths["adv"], paths["base"])]
            assert min(far) > 50.0  # and took the UAVs elsewhere than the baseline


# ------------------------------------------------------------------ front-ends


NOFLY = ("waypoint", "residual", "collision", "uav", "nofly", "ground", "wind")


def _nofly_line(name="test_line_fe", east=900.0, **kw):
    import uav_subsume_env.guidance.examples  # noqa: F401 - registers nofly

    sc = _line(NOFLY, time_limit=30.0, start_jitter=(10.0, 5.0, 0.05), **kw)
    go = {"layer_params": {"nofly": {"east": east}}}
    return _register_scenario(name, sc.replace(guidance_overrides=go))


def test_engine_pettingzoo_and_vector_env_fly_the_user_layer_alike():
    """The engine, the PettingZoo env and the SB3 vector env: the same observations
    bit for bit, the layer's activity in the observation and the infos."""
    from uav_subsume_env.envs.engine import Engine
    from uav_subsume_env.envs.parallel import parallel_env
    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    name, seeds = _nofly_line(), [3, 8]
    eng = Engine(name, len(seeds))
    O = eng.reset(seeds)
    envs = [parallel_env(name) for _ in seeds]
    base = parallel_env(name, layers=tuple(x for x in NOFLY if x != "nofly"))
    dim = eng.observation_box.shape[0]
    assert dim == base.observation_space("uav_0").shape[0] + 1
    for e, (env, s) in enumerate(zip(envs, seeds)):
        obs, _ = env.reset(seed=s)
        assert np.array_equal(obs["uav_0"], O[2 * e])
    venv = UavSubsumeVecEnv(name, n_envs=1, seed=3)
    vo = venv.reset()
    assert np.array_equal(vo[:2], O[:2])
    seen = False
    for t in range(eng.max_cycles):
        A = np.random.default_rng(t).uniform(-0.2, 0.2, (eng.n, 3)).astype(np.float32)
        r = eng.step(A)
        vo, *_ = venv.step(A[:2])
        for e, env in enumerate(envs):
            if not env.agents:
                continue
            live = list(env.agents)
            obs, _, _, _, info = env.step(
                {a: A[2 * e + env.possible_agents.index(a)] for a in live}
            )
            for a in live:
                k = 2 * e + env.possible_agents.index(a)
                assert np.array_equal(obs[a], r.observations[k])
                assert list(info[a]["activity"]) == list(NOFLY)
                assert list(info[a]["activity"].values()) == r.activity[k].tolist()
                seen = seen or info[a]["activity"]["nofly"]
        if t < 50:
            assert np.array_equal(vo, r.observations[:2])
        if not any(env.agents for env in envs):
            break
    assert seen


def test_a_layer_sees_its_own_env_among_many():
    """A layer that reads its env's UAVs (``formation``: the leader's row of
    ``p_u_n``, its own index ``uav``) flies env e among 10 envs (the driver takes
    them in chunks of 8) exactly as env e alone."""
    import uav_subsume_env.guidance.examples  # noqa: F401 - registers formation
    from uav_subsume_env.envs.engine import Engine

    def fly(seeds):
        eng = Engine("formation", len(seeds))
        eng.reset(seeds)
        A = np.zeros((eng.n, 3))
        for _ in range(40):
            eng.step(A, reward=False, observe=False)
        return eng.n_uavs, np.array(eng.sim.x)

    U, big = fly(list(range(10)))
    for e in (3, 9):  # rows not at the start of a chunk
        _, one = fly([e])
        np.testing.assert_array_equal(one, big[e * U : (e + 1) * U])


def test_harness_engines_agree_and_figures_name_the_layer(tmp_path):
    from uav_subsume_env.evaluation.figures import plot_activity
    from uav_subsume_env.evaluation.harness import evaluate

    name = _nofly_line()
    out = {}
    for engine in ("env", "batched"):
        out[engine] = evaluate(
            name, "baseline", episodes=2, workers=1, engine=engine, progress=False,
            keep_records=True,
        )  # fmt: skip
    a, b = out["env"], out["batched"]
    for ra, rb in zip(a.records, b.records):
        for k in ("t", "p_n", "alive", "activity", "delta", "uav_distance"):
            np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k), err_msg=k)
    assert a.config["registered_layers"][0]["name"] == "nofly"
    rec = a.records[0]
    assert rec.activity[..., rec.layers.index("nofly")].any()
    fig = plot_activity(rec)
    labels = [t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()]
    assert "nofly" in labels, labels


def _cli(*args, env_extra=None):
    import os

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        ["tests/guidance", os.environ.get("PYTHONPATH", "")])}  # fmt: skip
    return subprocess.run(
        [sys.executable, "-m", "uav_subsume_env.cli", *args],
        capture_output=True, text=True, env=env,
    )  # fmt: skip


def test_cli_flies_a_user_layer_with_import_and_set(tmp_path):
    layers = '["waypoint","point_ne","residual","collision","ground","wind"]'
    common = ["evaluate", "--scenario", "paper_single", "--episodes", "1",
              "--time-limit", "3", "--workers", "1", "--quiet"]  # fmt: skip
    r = _cli(*common, "--import", "user_layer_defs", "--set", f"layers={layers}",
             "--out", str(tmp_path / "ok"))  # fmt: skip
    assert r.returncode == 0, r.stderr
    import json

    summary = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert summary["config"]["registered_layers"][0]["name"] == "point_ne"
    r = _cli(*common, "--set", f"layers={layers}")
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "'point_ne'" in err[0] and "not registered" in err[0]


def test_saved_scenario_with_a_user_layer_loads_only_when_registered(tmp_path):
    from uav_subsume_env.envs.scenario import Scenario, make_scenario

    sc = make_scenario("nofly")
    path = sc.save(tmp_path / "nofly.json")
    assert Scenario.load(path) == sc
    assert make_scenario(str(path)) == sc
    code = (
        "from uav_subsume_env.envs.scenario import Scenario\n"
        f"Scenario.load({str(path)!r})"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert "'nofly'" in last and "not registered" in last, last
    r = _cli("evaluate", "--scenario", str(path), "--episodes", "1",
             "--time-limit", "1", "--workers", "1", "--quiet")  # fmt: skip
    assert r.returncode == 2 and "'nofly'" in r.stderr and "\n" not in r.stderr.strip()
    r = _cli("evaluate", "--scenario", str(path), "--episodes", "1",
             "--time-limit", "1", "--workers", "1", "--quiet",
             "--import", "uav_subsume_env.guidance.examples")  # fmt: skip
    assert r.returncode == 0, r.stderr


def test_rllib_env_config_carries_the_layer_definitions():
    """RLlib's env runners build the env from ``env_config`` in other processes: the
    registered layers travel with it and register there."""
    import json

    from uav_subsume_env.envs.rllib import env_config

    layers = ["waypoint", "point_ne", "residual", "collision", "ground", "wind"]
    cfg = env_config("paper_single", {"layers": layers, "time_limit": 2.0})
    assert cfg["layer_defs"][0]["name"] == "point_ne"
    out = _fresh_python(
        "import json; from uav_subsume_env.envs.rllib import make_parallel_env;"
        f"env = make_parallel_env(json.loads({json.dumps(cfg)!r}));"
        "print(env.unwrapped.layers)"
    )
    assert "point_ne" in out


def test_a_limited_layer_below_a_safety_layer_is_off_from_a_detection():
    """From a threat detected by a safety layer above (a building in the box) a
    registered layer is off, and stays off registered_hold after the last detection;
    with ``limited=False`` or ``residual_detect_limit=False`` it is not."""
    from uav_subsume_env.guidance.layers import unregister_layer

    p, v = np.array([[0.0, 0.0, -100.0]]), np.array([[0.0, 50.0, 0.0]])
    inp = make_input(p, v, p_o_n=[[[0.0, 150.0, -100.0]]])  # ahead, in the box
    layers = ("waypoint", "point_ne", "collision", "ground", "wind")
    angle = {}
    for name, cfg in (
        ("point_ne", CFG),
        ("point_ne", GuidanceConfig(residual_detect_limit=False)),
        ("free_ne", CFG),
    ):
        if name == "free_ne":
            register_layer(name, defs.point_north_east, limited=False, replace=True)
        lay = tuple(name if x == "point_ne" else x for x in layers)
        st = forced_state(1, lay, cfg, [[0.0, 3000.0, -100.0]])
        res, _ = run_compose(lay, inp, st, config=cfg)
        rel = quat_multiply(quat_conjugate(res.q_frames[:, 0]), res.q_frames[:, 1])
        angle[(name, cfg.residual_detect_limit)] = np.linalg.norm(quat_to_rotvec(rel))
    unregister_layer("free_ne")
    assert angle[("point_ne", True)] == 0.0
    assert angle[("point_ne", False)] > 0.5 and angle[("free_ne", True)] > 0.5
    # the hold: threat for one step, then none; off for registered_hold = 2 s
    g = SubsumptionGuidance(CFG, 1, layers=layers, waypoints_n=[[0, 3000.0, -100]])
    clear = make_input(p, v, p_o_n=[[[500.0, 150.0, -100.0]]])  # aside: no threat
    on = [bool(g(inp).activity[0, 1])]
    on += [bool(g(clear).activity[0, 1]) for _ in range(250)]
    assert not any(on[:200]) and all(on[202:])
    assert g.kstate.user_hold[0, 0] <= 1e-9  # counted down to zero, not reset
