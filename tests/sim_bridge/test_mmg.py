"""MMG right-hand side and RK4: signs, equilibria, symmetry, low-speed guards."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from sim_bridge.maneuvers import turning_circle
from sim_bridge.mmg import CALM, ExternalLoads, MmgModel, ShipState, mmg_derivatives, rk4_step
from sim_bridge.simulator import VesselSimulator
from sim_bridge.vessel import load_vessel, with_changes

ROOT = Path(__file__).resolve().parents[2]
KVLCC2 = load_vessel(ROOT / "configs" / "vessels" / "kvlcc2.yaml")


def test_straight_equilibrium_is_steady():
    """At U_0 with self-propulsion n_P, rudder amidships: all accelerations vanish."""
    model = MmgModel(KVLCC2)
    d = mmg_derivatives(ShipState(u_mps=1.179), 0.0, 0.0, CALM, model)
    assert abs(d.u_dot_mps2) < 1e-12
    assert abs(d.v_dot_mps2) < 1e-12
    assert abs(d.r_dot_rad_s2) < 1e-12
    assert d.north_dot_mps == pytest.approx(1.179, abs=1e-12)


@pytest.mark.parametrize("u0", [0.6, 1.8])
def test_straight_run_settles_at_propeller_equilibrium(u0):
    """From a wrong speed, constant n_P drives u to the self-propulsion speed U_0."""
    sim = VesselSimulator(KVLCC2, None, ShipState(u_mps=u0), 0.1)
    for _ in range(3000):           # 300 s = 50 L/U
        sim.step(0.0)
    assert sim.state.u_mps == pytest.approx(1.179, abs=0.002)
    assert abs(sim.state.v_mps) < 1e-9
    assert abs(sim.state.psi_rad) < 1e-9


def test_positive_rudder_turns_to_starboard():
    model = MmgModel(KVLCC2)
    d = mmg_derivatives(ShipState(u_mps=1.179), math.radians(10.0), 0.0, CALM, model)
    assert d.r_dot_rad_s2 > 1e-4
    assert d.v_dot_mps2 < 0.0          # stern pushed to port: midship sway to port at first


def test_symmetric_hull_turns_are_mirror_images():
    """With symmetric wake/flow-straightening coefficients, port = starboard exactly."""
    sym = with_changes(KVLCC2, propeller={"c_2_pos": 1.35, "c_2_neg": 1.35},
                       rudder={"gamma_r_pos": 0.52, "gamma_r_neg": 0.52})
    stbd = turning_circle(sym, 35.0, "starboard", dt_s=0.1, heading_change_deg=360.0)
    port = turning_circle(sym, 35.0, "port", dt_s=0.1, heading_change_deg=360.0)
    assert stbd.advance_over_L == pytest.approx(port.advance_over_L, abs=1e-9)
    assert stbd.tactical_diameter_over_L == pytest.approx(port.tactical_diameter_over_L, abs=1e-9)
    assert stbd.steady_drift_deg == pytest.approx(-port.steady_drift_deg, abs=1e-6)


def test_exp_wake_option_changes_port_turn():
    """docs/vessels.md, KVLCC2 sensitivity: the exp(-4 beta^2) wake gives port 35 deg DT about 2.82 L."""
    alt = with_changes(KVLCC2, propeller={"wake_model": "exp"})
    res = turning_circle(alt, 35.0, "port", dt_s=0.05, heading_change_deg=200.0)
    assert res.tactical_diameter_over_L == pytest.approx(2.82, abs=0.05)


def test_kijima_abs_terms_enter_sway_force():
    """A Y_v|v|' term adds 0.5 rho L d Y_v|v|' v|v| to Y (closed form), also at v < 0."""
    base = MmgModel(KVLCC2)
    alt = MmgModel(with_changes(KVLCC2, hull={"y_vabsv": -0.5}))
    m = KVLCC2.mass_kg
    p = KVLCC2.principal
    q = 0.5 * p.rho_kg_m3 * p.length_m * p.draft_m
    for v in (0.1, -0.1):
        s = ShipState(u_mps=1.1, v_mps=v)
        d0 = mmg_derivatives(s, 0.0, 0.0, CALM, base)
        d1 = mmg_derivatives(s, 0.0, 0.0, CALM, alt)
        # difference in (m + m_y) v_dot + x_G m r_dot equals the added force
        nd = 0.5 * p.rho_kg_m3 * p.length_m ** 2 * p.draft_m
        dy = (m + KVLCC2.added_mass.m_y * nd) * (d1.v_dot_mps2 - d0.v_dot_mps2) \
            + p.x_g_m * m * (d1.r_dot_rad_s2 - d0.r_dot_rad_s2)
        assert dy == pytest.approx(q * -0.5 * v * abs(v), rel=1e-9)


def test_low_speed_guard_is_finite():
    model = MmgModel(KVLCC2)
    for st in (ShipState(), ShipState(v_mps=0.01), ShipState(u_mps=-0.01, r_rad_s=0.01)):
        d = mmg_derivatives(st, math.radians(35.0), 0.0, CALM, model)
        assert all(math.isfinite(x) for x in (d.u_dot_mps2, d.v_dot_mps2, d.r_dot_rad_s2))
    # propeller alone accelerates the ship from rest: u_dot = (1-t_P) T / (m + m_x) > 0
    d = mmg_derivatives(ShipState(), 0.0, 0.0, CALM, model)
    assert d.u_dot_mps2 > 0.0


def test_rk4_step_matches_small_step_euler_limit():
    """One RK4 step equals the average of many tiny Euler steps (smooth regime)."""
    model = MmgModel(KVLCC2)
    s0 = ShipState(u_mps=1.1, v_mps=-0.05, r_rad_s=0.02)
    delta = math.radians(10.0)
    s1 = rk4_step(s0, delta, 0.0, CALM, model, 0.5)
    s = s0
    for _ in range(5000):
        d = mmg_derivatives(s, delta, 0.0, CALM, model)
        h = 0.5 / 5000
        s = ShipState(s.u_mps + h * d.u_dot_mps2, s.v_mps + h * d.v_dot_mps2,
                      s.r_rad_s + h * d.r_dot_rad_s2, s.north_m + h * d.north_dot_mps,
                      s.east_m + h * d.east_dot_mps, s.psi_rad + h * d.psi_dot_rad_s)
    assert s1.r_rad_s == pytest.approx(s.r_rad_s, rel=1e-3)
    assert s1.north_m == pytest.approx(s.north_m, rel=1e-4)


def test_current_enters_kinematics_only():
    model = MmgModel(KVLCC2)
    ext = ExternalLoads(current_north_mps=0.0, current_east_mps=0.3)
    d = mmg_derivatives(ShipState(u_mps=1.179), 0.0, 0.0, ext, model)
    assert abs(d.u_dot_mps2) < 1e-12
    assert d.east_dot_mps == pytest.approx(0.3, abs=1e-12)
