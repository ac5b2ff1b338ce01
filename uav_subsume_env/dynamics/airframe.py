"""Fixed-wing airframe parameters (PHYSICS.md §2.5), SI units throughout.

Two presets:

* ``AEROSONDE_MAVSIM`` (Set A): exactly the mavsim Aerosonde [S1]. Reproduces the
  published check vectors, but cannot fly level above about 37 m/s.
* ``AEROSONDE_50`` (Set B, the project default): Set A with ``C_D_p = 0.043`` and
  ``KV_rpm = 300`` so that the paper's 50 m/s can be trimmed with margin.

Variants: ``dataclasses.replace(AEROSONDE_50, mass=12.0)``; unknown keys raise.

The compiled kernels (``dynamics.fixedwing``, ``dynamics.autopilot``) take
:class:`AirframeParams`, a NamedTuple of the same numbers plus the derived ones, made
once per airframe by :attr:`Airframe.params`.

>>> round(AEROSONDE_50.AR, 2)
15.24
>>> AEROSONDE_50.params.C_L_alpha
5.61
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Airframe",
    "AirframeParams",
    "airframe_params",
    "AEROSONDE_MAVSIM",
    "AEROSONDE_50",
    "AIRFRAMES",
]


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

    @property
    def params(self) -> AirframeParams:
        """:class:`AirframeParams` of this airframe, for the compiled kernels."""
        return airframe_params(self)


class AirframeParams(NamedTuple):
    """Numbers of an :class:`Airframe` as the compiled kernels read them (SI units).

    The first block repeats the :class:`Airframe` fields of the same names (``name``
    and the unused ``C_D_0``, ``C_D_alpha`` left out). The rest are derived once
    (PHYSICS.md §2.1-2.3), so that no kernel recomputes them:

    * inertia: ``Gamma = Jx Jz - Jxz^2`` and Beard & McLain's ``Gamma_1 .. Gamma_8``
      of ``J w_dot = -w x J w + tau``; ``Gamma_3 = J_inv_xx``, ``Gamma_4 =
      J_inv_xz``, ``Gamma_8 = J_inv_zz`` are stored as the ``J_inv_*`` entries of
      ``J^-1 = [[J_inv_xx, 0, J_inv_xz], [0, J_inv_yy, 0], [J_inv_xz, 0, J_inv_zz]]``;
    * aerodynamics: ``AR``, ``k_ind = 1 / (pi e AR)``, ``rho_S_2 = rho S / 2`` (so
      ``qbar S = rho_S_2 Va^2``), ``mg``, and the stall blend ``1 - sigma(alpha) =
      1 / (stall_a + stall_b cosh(M alpha))`` (PHYSICS §2.2 rewritten with
      ``k = exp(M alpha0)``: ``stall_a = (1 + k^2) / k^2``, ``stall_b = 2 / k``);
    * motor (PHYSICS §2.3): ``K_V``, ``K_Q`` and the propeller-speed balance
      ``prop_a W^2 + (prop_b1 Va + prop_b0) W + prop_c2 Va^2 + prop_ci0 +
      prop_cV delta_t = 0``. Its larger root is written ``W = sqrt(disc) + W_Va Va +
      W_0`` with ``disc = disc_Va2 Va^2 + disc_Va Va + disc_0 + disc_dt delta_t``
      (the quadratic formula with ``1 / (2 prop_a)`` folded in);
    * propeller: with ``J = kJ Va / W`` (``kJ = 2 pi / D``) and ``kT = rho D^4 /
      (4 pi^2)``, thrust and torque are polynomials in ``(Va, W)``: ``T_p = T_Va2
      Va^2 + T_VaW Va W + T_W2 W^2`` (``T_W2 = kT C_T0``, ``T_VaW = kT C_T1 kJ``,
      ``T_Va2 = kT C_T2 kJ^2``) and ``Q_p = Q_Va2 Va^2 + Q_VaW Va W + Q_W2 W^2``
      (``kQ = rho D^5 / (4 pi^2)`` with the ``C_Q`` coefficients).
    """

    # --- Airframe fields ----------------------------------------------------
    mass: float
    Jx: float
    Jy: float
    Jz: float
    Jxz: float
    S_wing: float
    b: float
    c: float
    rho: float
    gravity: float
    e_oswald: float
    C_L_0: float
    C_L_alpha: float
    C_L_q: float
    C_L_delta_e: float
    C_D_p: float
    C_D_q: float
    C_D_delta_e: float
    C_m_0: float
    C_m_alpha: float
    C_m_q: float
    C_m_delta_e: float
    M: float
    alpha0: float
    post_stall_drag: bool
    C_Y_0: float
    C_Y_beta: float
    C_Y_p: float
    C_Y_r: float
    C_Y_delta_a: float
    C_Y_delta_r: float
    C_ell_0: float
    C_ell_beta: float
    C_ell_p: float
    C_ell_r: float
    C_ell_delta_a: float
    C_ell_delta_r: float
    C_n_0: float
    C_n_beta: float
    C_n_p: float
    C_n_r: float
    C_n_delta_a: float
    C_n_delta_r: float
    D_prop: float
    KV_rpm: float
    R_motor: float
    i0: float
    V_max: float
    C_Q2: float
    C_Q1: float
    C_Q0: float
    C_T2: float
    C_T1: float
    C_T0: float
    delta_max: float
    # --- derived: rigid body ------------------------------------------------
    Gamma: float
    Gamma_1: float
    Gamma_2: float
    Gamma_5: float
    Gamma_6: float
    Gamma_7: float
    J_inv_xx: float
    J_inv_xz: float
    J_inv_yy: float
    J_inv_zz: float
    # --- derived: aerodynamics ----------------------------------------------
    AR: float
    k_ind: float
    rho_S_2: float
    mg: float
    stall_a: float
    stall_b: float
    # --- derived: motor and propeller ---------------------------------------
    K_V: float
    K_Q: float
    prop_a: float
    prop_b0: float
    prop_b1: float
    prop_c2: float
    prop_ci0: float
    prop_cV: float
    disc_Va2: float
    disc_Va: float
    disc_0: float
    disc_dt: float
    W_Va: float
    W_0: float
    kJ: float
    kT: float
    T_Va2: float
    T_VaW: float
    T_W2: float
    Q_Va2: float
    Q_VaW: float
    Q_W2: float


_UNUSED = ("name", "C_D_0", "C_D_alpha")
_BY_ID: dict[int, tuple[Airframe, AirframeParams]] = {}


def airframe_params(af: Airframe) -> AirframeParams:
    """:class:`AirframeParams` of ``af`` (cached: by identity, then by value)."""
    hit = _BY_ID.get(id(af))
    if hit is not None and hit[0] is af:
        return hit[1]
    p = _airframe_params(af)
    if len(_BY_ID) > 256:
        _BY_ID.clear()
    _BY_ID[id(af)] = (af, p)
    return p


@functools.lru_cache(maxsize=64)
def _airframe_params(af: Airframe) -> AirframeParams:
    base = {f.name: getattr(af, f.name) for f in fields(af) if f.name not in _UNUSED}
    base = {k: (v if k == "post_stall_drag" else float(v)) for k, v in base.items()}
    Jx, Jy, Jz, Jxz = af.Jx, af.Jy, af.Jz, af.Jxz
    G = Jx * Jz - Jxz**2
    # motor: a W^2 + (b1 Va + b0) W + c2 Va^2 + ci0 + cV delta_t = 0
    rho, D = af.rho, af.D_prop
    KQ = af.K_Q
    a = rho * D**5 * af.C_Q0 / (4.0 * math.pi**2)
    b0 = KQ * af.K_V / af.R_motor
    b1 = rho * D**4 * af.C_Q1 / (2.0 * math.pi)
    c2 = rho * D**3 * af.C_Q2
    ci0 = KQ * af.i0
    cV = -KQ * af.V_max / af.R_motor
    s2a = 1.0 / (4.0 * a * a)  # (1 / (2 a))^2
    kJ = 2.0 * math.pi / D
    kT = rho * D**4 / (4.0 * math.pi**2)
    kQ = rho * D**5 / (4.0 * math.pi**2)
    k = math.exp(af.M * af.alpha0)
    return AirframeParams(
        **base,
        Gamma=G,
        Gamma_1=Jxz * (Jx - Jy + Jz) / G,
        Gamma_2=(Jz * (Jz - Jy) + Jxz**2) / G,
        Gamma_5=(Jz - Jx) / Jy,
        Gamma_6=Jxz / Jy,
        Gamma_7=((Jx - Jy) * Jx + Jxz**2) / G,
        J_inv_xx=Jz / G,
        J_inv_xz=Jxz / G,
        J_inv_yy=1.0 / Jy,
        J_inv_zz=Jx / G,
        AR=af.AR,
        k_ind=1.0 / (math.pi * af.e_oswald * af.AR),
        rho_S_2=0.5 * af.rho * af.S_wing,
        mg=af.mass * af.gravity,
        stall_a=(1.0 + k * k) / (k * k),
        stall_b=2.0 / k,
        K_V=af.K_V,
        K_Q=KQ,
        prop_a=a,
        prop_b0=b0,
        prop_b1=b1,
        prop_c2=c2,
        prop_ci0=ci0,
        prop_cV=cV,
        disc_Va2=(b1 * b1 - 4.0 * a * c2) * s2a,
        disc_Va=2.0 * b1 * b0 * s2a,
        disc_0=(b0 * b0 - 4.0 * a * ci0) * s2a,
        disc_dt=-4.0 * a * cV * s2a,
        W_Va=-b1 / (2.0 * a),
        W_0=-b0 / (2.0 * a),
        kJ=kJ,
        kT=kT,
        T_Va2=kT * af.C_T2 * kJ**2,
        T_VaW=kT * af.C_T1 * kJ,
        T_W2=kT * af.C_T0,
        Q_Va2=kQ * af.C_Q2 * kJ**2,
        Q_VaW=kQ * af.C_Q1 * kJ,
        Q_W2=kQ * af.C_Q0,
    )


#: Set A: exactly mavsim's Aerosonde [S1]; reproduces the published checks.
AEROSONDE_MAVSIM = Airframe(name="aerosonde_mavsim", C_D_p=0.0, KV_rpm=145.0)
#: Set B: the paper airframe, trimmable at 50 m/s (C_D_p = 0.043, KV = 300).
AEROSONDE_50 = Airframe()

AIRFRAMES: dict[str, Airframe] = {
    "aerosonde_mavsim": AEROSONDE_MAVSIM,
    "aerosonde_50": AEROSONDE_50,
}
