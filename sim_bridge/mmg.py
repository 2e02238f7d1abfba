"""3-DOF MMG standard manoeuvring model and a fixed-step RK4.

Source: Yasukawa, H., Yoshimura, Y. (2015), "Introduction of MMG standard method for ship
maneuvering predictions", J. Mar. Sci. Technol. 20, 37-52, doi:10.1007/s00773-014-0293-y
(below: "the MMG standard").

Sign conventions (stated once, used everywhere in sim_bridge):

- Earth frame: x0 = north [m], y0 = east [m]; heading psi clockwise from north [rad].
- Body frame at midship: u forward, v starboard [m/s], r positive bow-to-starboard [rad/s].
- Velocities u, v are relative to the water (current enters only the kinematics, as
  for a uniform current in Fossen 2011, "Handbook of Marine Craft Hydrodynamics and
  Motion Control", Wiley); position is over ground.
- MMG drift angle beta = atan2(-v, u) (positive in a starboard turn); it is NOT the
  guidance sideslip atan2(v, u).
- Rudder delta positive = the deflection that turns the ship to starboard (N_R > 0).

The parts follow the MMG standard's sections: motion equations about midship, hull
forces, propeller (thrust, wake with C_1/C_2), rudder (normal force, effective inflow,
hull-rudder interaction). The right-hand side and the RK4 step are the simulator's hot path
(tools/bench.py): plain scalar code compiled by numba (`_accel`, `_rk4`), the vessel's
constants precomputed once into one array (`mmg_constants`).
Hull polynomials are evaluated in a division-free dimensional form (the non-dimensional
polynomials multiplied out by U^2) with U guarded by U_min = 1 % of the service speed;
the rudder inflow u_R is multiplied out by u_P = u (1 - w_P), algebraically the standard's
form for u > 0 and finite at u = 0 (docs/vessels.md, "Conventions").
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np
from numba import njit

from sim_bridge.vessel import VesselParams

AccelFn = Callable[[float, float, float, float, float, float, float], tuple[float, float, float]]
Rk4Fn = Callable[..., tuple[float, float, float, float, float, float]]


@dataclass(frozen=True)
class ShipState:
    """Ship state: body velocities relative to water at midship, ground position, heading."""

    u_mps: float = 0.0
    v_mps: float = 0.0               # positive to starboard
    r_rad_s: float = 0.0             # positive bow to starboard
    north_m: float = 0.0
    east_m: float = 0.0
    psi_rad: float = 0.0             # continuous (not wrapped)

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.u_mps, self.v_mps, self.r_rad_s, self.north_m, self.east_m, self.psi_rad)


@dataclass(frozen=True)
class StateDot:
    """Time derivative of ShipState (plus the rudder rate that was fed in)."""

    u_dot_mps2: float
    v_dot_mps2: float
    r_dot_rad_s2: float
    north_dot_mps: float
    east_dot_mps: float
    psi_dot_rad_s: float
    rudder_dot_rad_s: float = 0.0


@dataclass(frozen=True)
class ExternalLoads:
    """Environmental loads about midship, body axes, plus the current (held over a step).

    The current is uniform, flowing towards current_north/east (earth frame) [m/s].
    """

    x_n: float = 0.0                 # surge force [N]
    y_n: float = 0.0                 # sway force, starboard positive [N]
    n_nm: float = 0.0                # yaw moment, bow-to-starboard positive [N m]
    current_north_mps: float = 0.0
    current_east_mps: float = 0.0


CALM = ExternalLoads()


def make_accel(params: VesselParams, propeller_rps: float | None = None) -> AccelFn:
    """Build the MMG acceleration function for one vessel (the MMG standard, module doc).

    Args:
        params: vessel. propeller_rps: n_P [rev/s]; None = params.propeller_rps
            (self-propulsion at the service speed unless configured).
    Returns:
        accel(u, v, r, delta, X_ext, Y_ext, N_ext) -> (u_dot, v_dot, r_dot), with u, v the
        water-relative body velocities at midship [m/s], r [rad/s], delta [rad],
        external loads [N, N, N m]; results in [m/s^2, m/s^2, rad/s^2].
    """
    return partial(_accel, mmg_constants(params, propeller_rps))


def mmg_constants(params: VesselParams, propeller_rps: float | None = None) -> np.ndarray:
    """The vessel's constants of the compiled right-hand side `_accel`, in _CONSTANTS' order.

    Args: as make_accel.
    """
    pr, am, h, pp, rd = params.principal, params.added_mass, params.hull, params.propeller, params.rudder
    rho, L, d = pr.rho_kg_m3, pr.length_m, pr.draft_m
    n_p = params.propeller_rps if propeller_rps is None else propeller_rps
    m = params.mass_kg
    nd_mass = 0.5 * rho * L * L * d
    nd_inertia = 0.5 * rho * L ** 4 * d
    m_x, m_y, j_z = am.m_x * nd_mass, am.m_y * nd_mass, am.j_z * nd_inertia
    i_zg = m * (pr.k_zz_over_l * L) ** 2
    x_g = pr.x_g_m
    # Eq. 2.1 solved for the accelerations.
    mmx, mmy, xgm = m + m_x, m + m_y, x_g * m
    a11, a12, a21, a22 = mmy, xgm, xgm, i_zg + x_g * x_g * m + j_z
    det = a11 * a22 - a12 * a21
    inv_mmx = 1.0 / mmx
    c_v_b1, c_v_b2 = a22 / det, -a12 / det      # v_dot = c_v_b1 b1 + c_v_b2 b2
    c_r_b1, c_r_b2 = -a21 / det, a11 / det      # r_dot = c_r_b1 b1 + c_r_b2 b2
    q = 0.5 * rho * L * d
    qL = q * L
    u_min = 0.01 * pr.service_speed_mps
    r0, xvv, xvr, xrr, xvvvv = h.r_0, h.x_vv, h.x_vr, h.x_rr, h.x_vvvv
    yv, yr, yvvv, yvvr, yvrr, yrrr, yva, yra = (h.y_v, h.y_r, h.y_vvv, h.y_vvr, h.y_vrr, h.y_rrr,
                                                h.y_vabsv, h.y_rabsr)
    nv, nr, nvvv, nvvr, nvrr, nrrr, nva, nra = (h.n_v, h.n_r, h.n_vvv, h.n_vvr, h.n_vrr, h.n_rrr,
                                                h.n_vabsv, h.n_rabsr)
    dia = pp.diameter_m
    one_tp = 1.0 - pp.t_p
    w_p0, one_wp0 = pp.w_p0, 1.0 - pp.w_p0
    k0, k1, k2 = pp.k_0, pp.k_1, pp.k_2
    x_p = pp.x_p_nd
    exp_wake = pp.wake_model == "exp"
    c1, c2p, c2n = pp.c_1, pp.c_2_pos - 1.0, pp.c_2_neg - 1.0
    nD = n_p * dia
    inv_nD = 1.0 / nD if nD > 0.0 else 0.0
    thrust_c = rho * n_p * n_p * dia ** 4
    urad_c = 8.0 * n_p * n_p * dia * dia / math.pi
    eta = dia / rd.span_m
    one_eta = 1.0 - eta
    eps, kap = rd.epsilon, rd.kappa
    l_r = rd.l_r_nd
    g_neg, g_pos = rd.gamma_r_neg, rd.gamma_r_pos
    fn_c = 0.5 * rho * rd.area_m2 * rd.f_alpha
    one_tr = 1.0 - rd.t_r
    one_ah = 1.0 + rd.a_h
    lever = (rd.x_r_nd + rd.a_h * rd.x_h_nd) * L
    # the kernel's constants, in the order of _CONSTANTS
    exp_wake = 1.0 if exp_wake else 0.0
    values = locals()
    return np.array([values[name] for name in _CONSTANTS], dtype=float)


# the order of mmg_constants' array, read by name at the top of _accel (one list for both)
_CONSTANTS = ("q", "qL", "u_min", "inv_mmx", "mmx", "mmy", "xgm", "c_v_b1", "c_v_b2", "c_r_b1",
              "c_r_b2", "L", "r0", "xvv", "xvr", "xrr", "xvvvv", "yv", "yr", "yvvv", "yvvr",
              "yvrr", "yrrr", "yva", "yra", "nv", "nr", "nvvv", "nvvr", "nvrr", "nrrr", "nva",
              "nra", "one_tp", "w_p0", "one_wp0", "k0", "k1", "k2", "x_p", "exp_wake", "c1",
              "c2p", "c2n", "inv_nD", "thrust_c", "urad_c", "eta", "one_eta", "eps", "kap",
              "l_r", "g_neg", "g_pos", "fn_c", "one_tr", "one_ah", "lever")


# compiled when this module is imported (explicit signatures; from numba's cache after the
# first time: docs/architecture.md, "Compiled kernels"), never in a step
@njit("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64, float64,"
      " float64)", cache=True)
def _accel(c: np.ndarray, u: float, v: float, r: float, delta: float, x_ext: float, y_ext: float,
           n_ext: float) -> tuple[float, float, float]:
    """The MMG right-hand side (compiled): (u_dot, v_dot, r_dot), constants c of mmg_constants."""
    sqrt, atan2, exp, sin, cos = math.sqrt, math.atan2, math.exp, math.sin, math.cos
    (q, qL, u_min, inv_mmx, mmx, mmy, xgm, c_v_b1, c_v_b2, c_r_b1, c_r_b2, L, r0, xvv, xvr,
     xrr, xvvvv, yv, yr, yvvv, yvvr, yvrr, yrrr, yva, yra, nv, nr, nvvv, nvvr, nvrr, nrrr, nva,
     nra, one_tp, w_p0, one_wp0, k0, k1, k2, x_p, exp_wake, c1, c2p, c2n, inv_nD, thrust_c,
     urad_c, eta, one_eta, eps, kap, l_r, g_neg, g_pos, fn_c, one_tr, one_ah, lever) = c   # _CONSTANTS' order
    uu = u * u
    vv = v * v
    U2 = uu + vv
    U = sqrt(U2)
    Ug = U if U > u_min else u_min
    inv_Ug = 1.0 / Ug
    rl = r * L
    beta = atan2(-v, u)                 # MMG drift angle at midship
    r_nd = rl * inv_Ug
    # 2.2 hull, division-free dimensional form (+ optional Kijima |.| terms).
    x_h = q * (-r0 * U2 + xvv * vv + xvr * v * rl + xrr * rl * rl + xvvvv * vv * vv * inv_Ug * inv_Ug)
    rl2 = rl * rl
    hv = (v if v >= 0.0 else -v) * v     # v |v|
    hr = (rl if rl >= 0.0 else -rl) * rl  # (rL) |rL|
    y_h = q * (yv * U * v + yr * U * rl
               + (yvvv * vv * v + yvvr * vv * rl + yvrr * v * rl2 + yrrr * rl2 * rl) * inv_Ug
               + yva * hv + yra * hr)
    n_h = qL * (nv * U * v + nr * U * rl
                + (nvvv * vv * v + nvvr * vv * rl + nvrr * v * rl2 + nrrr * rl2 * rl) * inv_Ug
                + nva * hv + nra * hr)
    # 2.3 propeller.
    beta_p = beta - x_p * r_nd
    if exp_wake != 0.0:
        one_wp = 1.0 - w_p0 * exp(-4.0 * beta_p * beta_p)
    elif beta_p > 0.0:
        one_wp = one_wp0 * (1.0 + (1.0 - exp(-c1 * beta_p)) * c2p)
    else:
        one_wp = one_wp0 * (1.0 + (1.0 - exp(c1 * beta_p)) * c2n)
    u_p = u * one_wp
    j = u_p * inv_nD
    kt = k0 + (k1 + k2 * j) * j
    x_p_force = one_tp * thrust_c * kt
    # 2.4 rudder (multiplied-out u_R).
    s = u_p * u_p + urad_c * kt
    s = sqrt(s) if s > 0.0 else 0.0
    a = u_p + kap * (s - u_p)
    s = eta * a * a + one_eta * u_p * u_p
    u_r = eps * sqrt(s) if s > 0.0 else 0.0
    beta_r = beta - l_r * r_nd
    v_r = U * (g_neg if beta_r < 0.0 else g_pos) * beta_r
    f_n = fn_c * (u_r * u_r + v_r * v_r) * sin(delta - atan2(v_r, u_r))
    cd = cos(delta)
    x_r = -one_tr * f_n * sin(delta)
    y_r = -one_ah * f_n * cd
    n_r = -lever * f_n * cd
    # 2.1 accelerations.
    X = x_h + x_p_force + x_r + x_ext
    Y = y_h + y_r + y_ext
    N = n_h + n_r + n_ext
    u_dot = (X + mmy * v * r + xgm * r * r) * inv_mmx
    b1 = Y - mmx * u * r
    b2 = N - xgm * u * r
    return u_dot, c_v_b1 * b1 + c_v_b2 * b2, c_r_b1 * b1 + c_r_b2 * b2


class MmgModel:
    """One vessel's MMG right-hand side, built once (constants precomputed).

    Args:
        params: vessel. propeller_rps: override n_P [rev/s] (None = vessel value).
    """

    def __init__(self, params: VesselParams, propeller_rps: float | None = None) -> None:
        self.params = params
        self.propeller_rps = params.propeller_rps if propeller_rps is None else propeller_rps
        self.constants = mmg_constants(params, self.propeller_rps)
        self.accel: AccelFn = partial(_accel, self.constants)
        # rk4(u, v, r, north, east, psi, delta0, rate, x_ext, y_ext, n_ext, c_n, c_e, dt)
        # -> the new (u, v, r, north, east, psi)
        self.rk4: Rk4Fn = partial(_rk4, self.constants)


def mmg_derivatives(state: ShipState, rudder_rad: float, rudder_rate_rad_s: float,
                    external: ExternalLoads, model: MmgModel) -> StateDot:
    """Time derivative of the ship state (the MMG standard, kinematics over ground with current).

    Args:
        state: present state. rudder_rad: actual rudder angle [rad].
        rudder_rate_rad_s: rudder angle rate [rad/s] (passed through as the rudder
            state's derivative). external: environmental loads and current.
        model: MmgModel of the vessel.
    Returns:
        StateDot.
    """
    u, v, r, _, _, psi = state.as_tuple()
    ud, vd, rd = model.accel(u, v, r, rudder_rad, external.x_n, external.y_n, external.n_nm)
    c, s = math.cos(psi), math.sin(psi)
    return StateDot(ud, vd, rd, u * c - v * s + external.current_north_mps,
                    u * s + v * c + external.current_east_mps, r, rudder_rate_rad_s)



@njit("UniTuple(float64, 6)(float64[::1], float64, float64, float64, float64, float64, float64,"
      " float64, float64, float64, float64, float64, float64, float64, float64)", cache=True)
def _rk4(c: np.ndarray, u: float, v: float, r: float, n: float, e: float, psi: float,
         d0: float, drate: float, xe: float, ye: float, ne: float,
         cn: float, ce: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """A classical RK4 step over [u, v, r, north, east, psi] of `_accel` (compiled).

    The rudder is a linear ramp over the step, delta(t0 + tau) = delta0 + rate * tau
    (the servo is advanced exactly per step, so the stages see the rudder the servo had);
    loads and current are held.

    Args:
        c: mmg_constants. u .. psi: the state at the start. d0, drate: rudder [rad] and its
        rate [rad/s]. xe, ye, ne: loads [N, N, N m]. cn, ce: current [m/s]. dt: step [s].
    Returns:
        The new (u, v, r, north, east, psi).
    """
    sin, cos = math.sin, math.cos
    h2 = 0.5 * dt
    dm = d0 + drate * h2
    a1u, a1v, a1r = _accel(c, u, v, r, d0, xe, ye, ne)
    cp, sp = cos(psi), sin(psi)
    k1n, k1e = u * cp - v * sp, u * sp + v * cp
    u2, v2, r2, p2 = u + h2 * a1u, v + h2 * a1v, r + h2 * a1r, psi + h2 * r
    a2u, a2v, a2r = _accel(c, u2, v2, r2, dm, xe, ye, ne)
    cp, sp = cos(p2), sin(p2)
    k2n, k2e = u2 * cp - v2 * sp, u2 * sp + v2 * cp
    u3, v3, r3, p3 = u + h2 * a2u, v + h2 * a2v, r + h2 * a2r, psi + h2 * r2
    a3u, a3v, a3r = _accel(c, u3, v3, r3, dm, xe, ye, ne)
    cp, sp = cos(p3), sin(p3)
    k3n, k3e = u3 * cp - v3 * sp, u3 * sp + v3 * cp
    u4, v4, r4, p4 = u + dt * a3u, v + dt * a3v, r + dt * a3r, psi + dt * r3
    a4u, a4v, a4r = _accel(c, u4, v4, r4, d0 + drate * dt, xe, ye, ne)
    cp, sp = cos(p4), sin(p4)
    k4n, k4e = u4 * cp - v4 * sp, u4 * sp + v4 * cp
    h6 = dt / 6.0
    return (u + h6 * (a1u + 2.0 * (a2u + a3u) + a4u),
            v + h6 * (a1v + 2.0 * (a2v + a3v) + a4v),
            r + h6 * (a1r + 2.0 * (a2r + a3r) + a4r),
            n + h6 * (k1n + 2.0 * (k2n + k3n) + k4n) + dt * cn,
            e + h6 * (k1e + 2.0 * (k2e + k3e) + k4e) + dt * ce,
            psi + h6 * (r + 2.0 * (r2 + r3) + r4))


def rk4_step(state: ShipState, rudder_rad: float, rudder_rate_rad_s: float,
             external: ExternalLoads, model: MmgModel, dt: float) -> ShipState:
    """Advance the state by dt with classical RK4 (rudder ramp, loads held over the step).

    Args:
        state: state at the start of the step. rudder_rad: rudder angle at the start [rad].
        rudder_rate_rad_s: rudder rate over the step [rad/s]. external: loads and current.
        model: MmgModel. dt: step [s], > 0.
    Returns:
        The state at t + dt.
    """
    return ShipState(*model.rk4(*state.as_tuple(), rudder_rad, rudder_rate_rad_s,
                                external.x_n, external.y_n, external.n_nm,
                                external.current_north_mps, external.current_east_mps, dt))
