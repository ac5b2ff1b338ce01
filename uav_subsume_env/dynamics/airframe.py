"""Fixed-wing airframe parameters (PHYSICS.md §2.5), SI units throughout.

Two presets:

* ``AEROSONDE_MAVSIM`` (Set A): exactly the mavsim Aerosonde [S1]. Reproduces the
  published check vectors, but cannot fly level above about 37 m/s.
* ``AEROSONDE_50`` (Set B, the project default): Set A with ``C_D_p = 0.043`` and
  ``KV_rpm = 300`` so that the paper's 50 m/s can be trimmed with margin.

Variants: ``dataclasses.replace(AEROSONDE_50, mass=12.0)``; unknown keys raise.

>>> round(AEROSONDE_50.AR, 2)
15.24
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

__all__ = ["Airframe", "AEROSONDE_MAVSIM", "AEROSONDE_50", "AIRFRAMES"]


@dataclass(frozen=True, slots=True)
class Airframe:
    """Rigid-body, aerodynamic and propulsion parameters of one fixed-wing airframe.

    Coefficients are per radian; rate derivatives use the non-dimensional rates
    ``c q / (2 Va)`` and ``b p / (2 Va)``. The defaults are Set B (``AEROSONDE_50``).
    """

    name: str = "aerosonde_50"
    # --- mass and inertia ---------------------------------------------------
    mass: float = 11.0  # kg
    Jx: float = 0.8244  # kg m^2
    Jy: float = 1.135  # kg m^2
    Jz: float = 1.759  # kg m^2
    Jxz: float = 0.1204  # kg m^2, product of inertia (J = [[Jx,0,-Jxz],...])
    # --- geometry and environment -------------------------------------------
    S_wing: float = 0.55  # m^2, wing area
    b: float = 2.8956  # m, wingspan
    c: float = 0.18994  # m, mean chord
    rho: float = 1.2682  # kg/m^3, air density
    gravity: float = 9.81  # m/s^2
    e_oswald: float = 0.9  # -, Oswald efficiency
    # --- longitudinal aerodynamics ------------------------------------------
    C_L_0: float = 0.23
    C_L_alpha: float = 5.61
    C_L_q: float = 7.95
    C_L_delta_e: float = 0.13
    C_D_p: float = 0.043  # parasitic drag; Set A has 0.0
    C_D_0: float = 0.043  # listed in [S1]; unused by the model (C_D_p form)
    C_D_alpha: float = 0.03  # listed in [S1]; unused by the model
    C_D_q: float = 0.0
    C_D_delta_e: float = 0.0135  # signed, as in [S1]
    C_m_0: float = 0.0135
    C_m_alpha: float = -2.74
    C_m_q: float = -38.21
    C_m_delta_e: float = -0.99
    M: float = 50.0  # -, stall blend sharpness
    alpha0: float = 0.47  # rad, stall blend angle
    post_stall_drag: bool = False  # PHYSICS §2.2 optional sigma-blended drag
    # --- lateral aerodynamics -----------------------------------------------
    C_Y_0: float = 0.0
    C_Y_beta: float = -0.98
    C_Y_p: float = 0.0
    C_Y_r: float = 0.0
    C_Y_delta_a: float = 0.075
    C_Y_delta_r: float = 0.19
    C_ell_0: float = 0.0
    C_ell_beta: float = -0.13
    C_ell_p: float = -0.51
    C_ell_r: float = 0.25
    C_ell_delta_a: float = 0.17
    C_ell_delta_r: float = 0.0024
    C_n_0: float = 0.0
    C_n_beta: float = 0.073
    C_n_p: float = 0.069
    C_n_r: float = -0.095
    C_n_delta_a: float = -0.011
    C_n_delta_r: float = -0.069
    # --- propulsion (McLain motor and propeller, PHYSICS §2.3) --------------
    D_prop: float = 0.508  # m, propeller diameter
    KV_rpm: float = 300.0  # RPM/V, motor speed constant; Set A has 145
    R_motor: float = 0.042  # Ohm
    i0: float = 1.5  # A, no-load current
    V_max: float = 44.4  # V, battery voltage at full throttle
    C_Q2: float = -0.01664
    C_Q1: float = 0.004970
    C_Q0: float = 0.005230
    C_T2: float = -0.1079
    C_T1: float = -0.06044
    C_T0: float = 0.09357
    # --- actuators -----------------------------------------------------------
    delta_max: float = 0.5236  # rad, saturation of delta_e, delta_a, delta_r

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name in ("name", "post_stall_drag"):
                continue
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(
                    f"Airframe.{f.name} must be a finite number, got {val!r}"
                )
        positive = (
            "mass Jx Jy Jz S_wing b c rho gravity e_oswald M alpha0 D_prop KV_rpm "
            "R_motor V_max C_Q0 delta_max"
        ).split()
        for key in positive:
            if getattr(self, key) <= 0.0:
                raise ValueError(
                    f"Airframe.{key} must be > 0, got {getattr(self, key)}"
                )
        if self.e_oswald > 1.0:
            raise ValueError(
                f"Airframe.e_oswald must be in (0, 1], got {self.e_oswald}"
            )
        if self.Jx * self.Jz <= self.Jxz**2:
            raise ValueError(
                f"inertia not positive definite: Jx*Jz = {self.Jx * self.Jz} must "
                f"exceed Jxz^2 = {self.Jxz**2}"
            )
        if self.alpha0 >= math.pi / 2:
            raise ValueError(
                f"Airframe.alpha0 must be in (0, pi/2) rad, got {self.alpha0}"
            )
        if self.delta_max > math.pi / 2:
            raise ValueError(
                f"Airframe.delta_max must be in (0, pi/2] rad, got {self.delta_max}"
            )
        if self.i0 < 0.0:
            raise ValueError(f"Airframe.i0 must be >= 0, got {self.i0}")
        if not isinstance(self.post_stall_drag, bool):
            raise ValueError("Airframe.post_stall_drag must be a bool")

    @property
    def J(self) -> NDArray[np.float64]:
        """(3, 3) inertia matrix about the CG in body axes [kg m^2]."""
        return np.array(
            [[self.Jx, 0.0, -self.Jxz], [0.0, self.Jy, 0.0], [-self.Jxz, 0.0, self.Jz]]
        )

    @property
    def J_inv(self) -> NDArray[np.float64]:
        """(3, 3) inverse of :attr:`J` [1/(kg m^2)]."""
        return np.linalg.inv(self.J)

    @property
    def AR(self) -> float:
        """Aspect ratio ``b^2 / S`` [-]."""
        return self.b**2 / self.S_wing

    @property
    def K_V(self) -> float:
        """Motor back-EMF constant ``60 / (2 pi KV_rpm)`` [V s/rad] (equals K_Q)."""
        return 60.0 / (2.0 * math.pi * self.KV_rpm)

    @property
    def K_Q(self) -> float:
        """Motor torque constant [N m/A], equal to :attr:`K_V` in SI units."""
        return self.K_V


#: Set A: exactly mavsim's Aerosonde [S1]; reproduces the published checks.
AEROSONDE_MAVSIM = Airframe(name="aerosonde_mavsim", C_D_p=0.0, KV_rpm=145.0)
#: Set B: the paper airframe, trimmable at 50 m/s (C_D_p = 0.043, KV = 300).
AEROSONDE_50 = Airframe()

AIRFRAMES: dict[str, Airframe] = {
    "aerosonde_mavsim": AEROSONDE_MAVSIM,
    "aerosonde_50": AEROSONDE_50,
}
