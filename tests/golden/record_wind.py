"""Record the wind golden set (steady wind + Dryden turbulence) from the numpy engine.

Run from the repository root against the ORIGINAL numpy engine (issue 11):

    PYTHONPATH=/work/numpy_ref python tests/golden/record_wind.py

Inputs (seed 20261218, :func:`inputs`):

* 1,000 altitudes (-20 m to 30 km, log-spread, plus the table nodes, the 1000 ft and
  2000 ft edges and the 10 ft clip) through ``dryden_parameters`` for five settings
  (Simulink default, moderate and severe POE with other W6 / L_high / h_min, the fixed
  Beard & McLain set);
* 300 random (L, sigma, Va) per axis through ``forming_filter``;
* 1,000 time constants (1e-3 s to 1e3 s) through ``ou_discrete``,
  ``double_pole_discrete`` (four steps) and ``double_pole_stationary``;
* ``Wind`` runs of 300 steps with per-aircraft streams
  (``SeedSequence(SEED).spawn(n)``): the main run has 1,000 aircraft with random mean
  winds (some calm, so the gust frame falls back to north), altitudes from the 10 ft
  clip through the 1000-2000 ft blend, airspeeds that dip below 0 for a few aircraft,
  and altitude / airspeed schedules (:func:`schedule`, plain elementwise arithmetic so
  the test rebuilds it exactly) that trigger the coefficient recomputation at different
  steps; dt changes at step 150; aircraft are reset at step 100 (same streams) and at
  step 200 (new streams and mean winds). A shared-Generator run (10 aircraft, block 16),
  a fixed-parameter run with a fixed gust heading and ``recompute_tol = 0``, and a
  turbulence-off run complete the set.

The main run stores every aircraft at a subsample of steps and the first
``N_FULL`` aircraft at every step (file < 2 MB). The test is
``tests/golden/test_golden_wind.py``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from uav_subsume_env.dynamics.wind import (
    DRYDEN_BEARD_LIGHT_LOW,
    DRYDEN_OFF,
    DRYDEN_SIMULINK,
    DrydenConfig,
    Wind,
    double_pole_discrete,
    double_pole_stationary,
    dryden_parameters,
    forming_filter,
    ou_discrete,
)

SEED = 20261218
N = 1000
STEPS = 300
N_FULL = 40  # aircraft of the main run recorded at every step
SUB_STEPS = np.array([0, 1, 2, 3, 49, 99, 100, 101, 149, 150, 151, 199, 200, 201, 299])
DTS = (1e-4, 0.01, 0.05, 0.2)
FT = 0.3048

PARAM_CONFIGS = {
    "simulink": DRYDEN_SIMULINK,
    "moderate": DrydenConfig(poe="moderate", W6=8.0, L_high=400.0),
    "severe": DrydenConfig(poe="severe", W6=20.0, h_min=1.0),
    "light_hmin": DrydenConfig(h_min=30.0, L_high=700.0),
    "beard": DRYDEN_BEARD_LIGHT_LOW,
}
FIXED_CONFIG = dataclasses.replace(
    DRYDEN_BEARD_LIGHT_LOW, component_heading=0.7, recompute_tol=0.0
)


def inputs() -> dict[str, np.ndarray]:
    """All inputs, drawn from one seeded Generator."""
    rng = np.random.default_rng(SEED)
    nodes = np.array([500, 1750, 3750, 7500, 15000, 25000, 35000, 45000, 55000])
    edges = np.array([-20.0, -1.0, 0.0, 3.048, 304.8, 609.6, 1000.0, 1e5])
    h_par = np.concatenate(
        (
            edges,
            nodes * FT,
            rng.uniform(-20.0, 700.0, 500),
            np.geomspace(1.0, 30000.0, N - 500 - edges.size - nodes.size),
        )
    )
    ff = {
        "ff_L": rng.uniform(3.0, 600.0, 300),
        "ff_sigma": rng.uniform(0.0, 5.0, 300),
        "ff_Va": rng.uniform(5.0, 80.0, 300),
    }
    T = np.geomspace(1e-3, 1e3, N)
    # main run: one row per aircraft
    mean = rng.normal(0.0, 6.0, (N, 3))
    mean[:, 2] *= 0.2
    mean[::25, 0:2] = 0.0  # calm: the gust frame falls back to north
    h0 = rng.uniform(2.0, 900.0, N)
    h0[:20] = rng.uniform(0.0, 4.0, 20)  # below the 10 ft clip
    Va0 = rng.uniform(15.0, 60.0, N)
    h_amp = rng.uniform(0.0, 60.0, N) * (rng.random(N) < 0.7)
    h_rate = rng.uniform(-2.0, 2.0, N) * (rng.random(N) < 0.5)
    Va_amp = rng.uniform(0.0, 6.0, N) * (rng.random(N) < 0.7)
    Va_amp[30:40] = Va0[30:40] + 5.0  # airspeed goes below 0: frozen gusts
    omega = rng.uniform(0.2, 3.0, (N, 2))
    phase = rng.uniform(0.0, 2.0 * np.pi, (N, 2))
    mean_200 = rng.normal(0.0, 6.0, (N, 3))
    return dict(
        h_par=h_par,
        T=T,
        mean=mean,
        h0=h0,
        Va0=Va0,
        h_amp=h_amp,
        h_rate=h_rate,
        Va_amp=Va_amp,
        omega=omega,
        phase=phase,
        mean_200=mean_200,
        **ff,
    )


def schedule(x: dict[str, np.ndarray], k: int, n: int):
    """(dt, h, Va) of step k for the first n aircraft of the main run."""
    dt = 0.01 if k < 150 else 0.02
    t = 0.01 * min(k, 150) + 0.02 * max(k - 150, 0)
    om, ph = x["omega"][:n], x["phase"][:n]
    h = (
        x["h0"][:n]
        + x["h_rate"][:n] * t
        + x["h_amp"][:n] * np.sin(om[:, 0] * t + ph[:, 0])
    )
    Va = x["Va0"][:n] + x["Va_amp"][:n] * np.sin(om[:, 1] * t + ph[:, 1])
    return dt, h, Va


def _streams(seed: int, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def _run(
    x: dict[str, np.ndarray], n: int, config: DrydenConfig, rngs, block: int
) -> dict[str, np.ndarray]:
    """300 steps of the schedule with resets at steps 100 and 200 (see module doc)."""
    wind = Wind(n, x["mean"][:n], config, rngs, block=block)
    _, h, Va = schedule(x, 0, n)
    out = {"reset0": wind.reset(h, Va)}
    winds = np.empty((STEPS, n, 3))
    per_aircraft = not isinstance(rngs, np.random.Generator) and rngs is not None
    for k in range(STEPS):
        dt, h, Va = schedule(x, k, n)
        if k == 100:
            mask = np.arange(n) % 7 == 3
            out["reset100"] = wind.reset(h, Va, mask)
        if k == 200:
            mask = np.arange(n) % 11 == 5
            new = _streams(SEED + 1, int(mask.sum())) if per_aircraft else None
            out["reset200"] = wind.reset(
                h, Va, mask, rngs=new, mean_wind_n=x["mean_200"][:n]
            )
        winds[k] = wind.step(dt, h, Va)
    out["winds"] = winds
    out["gust_n"] = wind.gust_n
    out["mean_wind_n"] = wind.mean_wind_n
    out["params"] = np.stack(wind.params)
    out["R_g_n"] = wind.R_g_n
    return out


def outputs(x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Everything recorded, keyed by name."""
    res: dict[str, np.ndarray] = {}
    for name, cfg in PARAM_CONFIGS.items():
        res[f"params_{name}"] = np.stack(dryden_parameters(x["h_par"], cfg))
    for axis in "uvw":
        A, B, C = zip(
            *(
                forming_filter(L, s, V, axis)
                for L, s, V in zip(x["ff_L"], x["ff_sigma"], x["ff_Va"])
            )
        )
        res[f"ff_{axis}_A"], res[f"ff_{axis}_B"], res[f"ff_{axis}_C"] = map(
            np.stack, (A, B, C)
        )
    T = x["T"]
    for j, dt in enumerate(DTS):
        res[f"ou_phi_{j}"], res[f"ou_q_{j}"] = ou_discrete(T, dt)
        res[f"dp_Phi_{j}"], res[f"dp_Q_{j}"] = double_pole_discrete(T, dt)
    res["dp_P"] = double_pole_stationary(T)
    res["dp_P_scalar"] = double_pole_stationary(2.5)

    main = _run(x, N, DRYDEN_SIMULINK, _streams(SEED, N), block=64)
    winds = main.pop("winds")
    res["main_sub"] = winds[SUB_STEPS]
    res["main_full"] = winds[:, :N_FULL]
    res.update({f"main_{k}": v for k, v in main.items()})
    for name, args in (
        ("shared", (10, DRYDEN_SIMULINK, np.random.default_rng(SEED + 2), 16)),
        ("fixed", (10, FIXED_CONFIG, _streams(SEED + 3, 10), 128)),
        ("off", (5, DRYDEN_OFF, None, 128)),
    ):
        res.update({f"{name}_{k}": v for k, v in _run(x, *args).items()})
    return res


if __name__ == "__main__":
    out = Path(__file__).with_name("wind.npz")
    np.savez_compressed(out, **outputs(inputs()))
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
