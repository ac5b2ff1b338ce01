"""Airframe presets and validation (PHYSICS.md §2.5)."""

import dataclasses
import math

import numpy as np
import pytest

from uav_subsume_env.dynamics.airframe import (
    AEROSONDE_50,
    AEROSONDE_MAVSIM,
    AIRFRAMES,
    Airframe,
)


def test_presets_differ_only_in_the_two_starred_entries():
    diff = {
        f.name
        for f in dataclasses.fields(Airframe)
        if getattr(AEROSONDE_MAVSIM, f.name) != getattr(AEROSONDE_50, f.name)
    }
    assert diff == {"name", "C_D_p", "KV_rpm"}
    assert AEROSONDE_MAVSIM.C_D_p == 0.0 and AEROSONDE_MAVSIM.KV_rpm == 145.0
    assert AEROSONDE_50.C_D_p == 0.043 and AEROSONDE_50.KV_rpm == 300.0
    assert AIRFRAMES == {
        "aerosonde_mavsim": AEROSONDE_MAVSIM,
        "aerosonde_50": AEROSONDE_50,
    }
    assert not AEROSONDE_50.post_stall_drag and not AEROSONDE_MAVSIM.post_stall_drag


def test_set_a_values_from_s1():
    a = AEROSONDE_MAVSIM
    assert (a.mass, a.Jx, a.Jy, a.Jz, a.Jxz) == (11.0, 0.8244, 1.135, 1.759, 0.1204)
    assert (a.S_wing, a.b, a.c, a.rho, a.gravity) == (
        0.55,
        2.8956,
        0.18994,
        1.2682,
        9.81,
    )
    assert (a.C_L_0, a.C_L_alpha, a.C_m_alpha, a.C_m_q) == (0.23, 5.61, -2.74, -38.21)
    assert (a.C_T2, a.C_T1, a.C_T0) == (-0.1079, -0.06044, 0.09357)
    assert (a.C_Q2, a.C_Q1, a.C_Q0) == (-0.01664, 0.004970, 0.005230)
    assert a.delta_max == 0.5236


def test_derived_properties():
    a = AEROSONDE_50
    assert a.AR == pytest.approx(15.24, abs=0.005)
    np.testing.assert_allclose(a.J @ a.J_inv, np.eye(3), atol=1e-14)
    assert a.J[0, 2] == -0.1204 and a.J[2, 0] == -0.1204
    assert AEROSONDE_MAVSIM.K_V == pytest.approx(0.065857, abs=1e-6)
    assert a.K_Q == pytest.approx(0.031831, abs=1e-6)
    assert a.K_V == pytest.approx(60.0 / (2.0 * math.pi * 300.0))


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"mass": 0.0}, "mass"),
        ({"Jxz": 2.0}, "positive definite"),
        ({"e_oswald": 1.5}, "e_oswald"),
        ({"S_wing": -1.0}, "S_wing"),
        ({"alpha0": 2.0}, "alpha0"),
        ({"C_L_alpha": float("nan")}, "C_L_alpha"),
        ({"delta_max": 0.0}, "delta_max"),
    ],
)
def test_validation_names_the_field(override, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(AEROSONDE_50, **override)


def test_frozen_and_replace_rejects_unknown_keys():
    with pytest.raises(dataclasses.FrozenInstanceError):
        AEROSONDE_50.mass = 12.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        dataclasses.replace(AEROSONDE_50, not_a_field=1.0)
    heavy = dataclasses.replace(AEROSONDE_50, mass=12.0)
    assert heavy.mass == 12.0 and hash(heavy) != hash(AEROSONDE_50)
