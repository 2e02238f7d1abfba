#!/usr/bin/env python3
"""Estimate and calibrate the Yupeng MMG model (docs/vessels.md, Yupeng); write its YAML.

Reproducible: deterministic, no randomness. Run from the repository root:

    .venv/bin/python tools/calibrate_yupeng.py                  # estimate, calibrate, print report
    .venv/bin/python tools/calibrate_yupeng.py --write configs/vessels/yupeng.yaml

Steps:
1. Inputs from the source paper's Table 1 plus our assumptions (docs/vessels.md, Decisions).
2. Estimate: Zhou et al. (1983) added masses, Kijima et al. (1990) hull Y, N with |.| terms,
   Yoshimura & Masumoto (2012) surge terms, ITTC-1957 resistance, Kijima/Taylor propeller and
   rudder interaction coefficients (each number's source is written beside it in the YAML).
3. Calibrate four multiplicative knobs on N_R', N_v', f_alpha and N_r|r|' by a bounded
   Gauss-Newton least-squares loop (finite differences, numpy only) against the real
   ship's 10/10 zigzag overshoots 4.3 / 8.9 deg and a 35 deg tactical diameter of 3.5 L
   (the middle of the plausible 3-4 L band for a C_b 0.72 ship; docs/vessels.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autopilot.types import ServoLimits  # noqa: E402
from sim_bridge.maneuvers import turning_circle, zigzag  # noqa: E402
from sim_bridge.vessel import (SEA_WATER_RHO_KG_M3, AddedMass, Hull, Principal,  # noqa: E402
                               Propeller, Rudder, VesselParams, Windage, with_changes)

RHO = SEA_WATER_RHO_KG_M3
NU = 1.19e-6                 # sea water kinematic viscosity at 15 C [m^2/s]
SERVICE_SPEED_MPS = 7.2      # decision: the paper's simulations start at u = 7.2 m/s (docs/vessels.md)
TARGET_OS1_DEG, TARGET_OS2_DEG, TARGET_DT_L = 4.3, 8.9, 3.5
DT_WEIGHT = 0.3              # DT only has to land in the plausible band; overshoots matter most
SEARCH_SAMPLES, SEARCH_SEED = 200, 0
SEARCH_BOX = ((0.6, 1.4), (0.6, 1.5), (0.8, 2.0), (0.0, 1.2), (0.2, 1.2))
DT_S = 0.25                  # calibration step: dt U/L = 0.0095 (RK4 is far from its error limit)
KNOBS = ("n_r", "n_v", "f_alpha", "n_rabsr", "y_vabsv")
# multiplicative bounds per knob (wider than a usual +-30 %: the Kijima |r|r term had to go
# most of the way to zero to bring DT from 5.6 L into the plausible band, see docs/vessels.md)
KNOB_BOUNDS = ((0.5, 1.6), (0.5, 1.6), (0.5, 1.6), (0.0, 1.6), (0.0, 1.6))

# Table 1 of the source paper and our assumptions (docs/vessels.md, Decisions).
INPUTS = {
    "length_m": (189.0, "paper Table 1"),
    "beam_m": (27.8, "paper Table 1"),
    "draft_m": (11.0, "paper Table 1"),
    "block_coefficient": (0.72, "paper Table 1"),
    "displacement_t": (42293.0, "paper Table 1 (volume = displacement / 1.025 t/m^3)"),
    "x_g_m": (-0.18, "paper Table 1 (x_c, G aft of midship)"),
    "rudder_area_m2": (38.0, "paper Table 1"),
    "propeller_diameter_m": (6.0, "ASSUMED (not in the paper), about 0.55 d"),
    "rudder_span_m": (8.0, "ASSUMED (not in the paper), aspect ratio H_R^2/A_R = 1.68"),
    "length_overall_m": (199.8, "public description of the ship"),
}


def estimate(speed_mps: float = SERVICE_SPEED_MPS) -> tuple[VesselParams, dict[str, str]]:
    """Empirical MMG model of Yupeng, before calibration (sources beside each number).

    Returns:
        (params, sources): sources maps "section.key" to where the number came from.
    """
    L, B, d = INPUTS["length_m"][0], INPUTS["beam_m"][0], INPUTS["draft_m"][0]
    cb = INPUTS["block_coefficient"][0]
    volume = INPUTS["displacement_t"][0] / 1.025
    x_g = INPUTS["x_g_m"][0]
    dia, span, area = (INPUTS["propeller_diameter_m"][0], INPUTS["rudder_span_m"][0],
                       INPUTS["rudder_area_m2"][0])
    src: dict[str, str] = {}
    m = RHO * volume
    m_nd = m / (0.5 * RHO * L * L * d)
    x_g_nd = x_g / L
    # Zhou et al. (1983) added masses (regression of Motora's charts)
    lb, db = L / B, d / B
    mx_m = 0.01 * (0.398 + 11.97 * cb * (1 + 3.73 * db) - 2.89 * cb * lb * (1 + 1.13 * db)
                   + 0.175 * cb * lb ** 2 * (1 + 0.541 * db) - 1.107 * lb * db)
    my_m = (0.882 - 0.54 * cb * (1 - 1.6 * db) - 0.156 * (1 - 0.673 * cb) * lb
            + 0.826 * db * lb * (1 - 0.678 * db) - 0.638 * cb * db * lb * (1 - 0.669 * db))
    jz_gyr = (L / 100.0) * (33 - 76.85 * cb * (1 - 0.784 * cb) + 3.43 * lb * (1 - 0.63 * cb))
    am = AddedMass(m_x=mx_m * m_nd, m_y=my_m * m_nd,
                   j_z=m * jz_gyr ** 2 / (0.5 * RHO * L ** 4 * d))
    for k in ("m_x", "m_y", "j_z"):
        src[f"added_mass.{k}"] = "Zhou et al. (1983) regression of Motora's charts"
    # Kijima et al. (1990) hull derivatives, drift-angle form converted with v' = -beta
    k = 2 * d / L
    cbl = cb * B / L
    hull = dict(
        y_v=-((math.pi / 2) * k + 1.4 * cbl),
        y_r=(m_nd + am.m_x) - 1.5 * cbl,
        n_v=-k,
        n_r=-0.54 * k + k * k,
        y_vabsv=-(2.5 * d * (1 - cb) / B + 0.5),
        y_rabsr=0.343 * d * cb / B - 0.07,
        y_vvr=1.5 * d * cb / B - 0.65,
        y_vrr=-(5.95 * d * (1 - cb) / B),
        n_vabsv=-(-0.96 * d * (1 - cb) / B + 0.066),
        n_rabsr=0.5 * cbl - 0.09,
        n_vvr=-57.5 * cbl ** 2 + 18.4 * cbl - 1.6,
        n_vrr=(0.5 * cb * d / B - 0.05),
        y_vvv=0.0, y_rrr=0.0, n_vvv=0.0, n_rrr=0.0,
    )
    for key in hull:
        src[f"hull.{key}"] = "Kijima et al. (1990), with |.| terms"
    for key in ("y_vvv", "y_rrr", "n_vvv", "n_rrr"):
        src[f"hull.{key}"] = "0: Kijima form uses |.| terms instead of cubic ones"
    # surge terms, Yoshimura & Masumoto (2012)
    hull.update(
        x_vv=1.15 * cb / lb - 0.18,
        x_vr=am.m_y - 1.91 * cb / lb + 0.08,
        x_rr=-0.085 * cb / lb + 0.008 - x_g_nd * am.m_y,
        x_vvvv=-6.68 * cb / lb + 1.1,
    )
    for key in ("x_vv", "x_vr", "x_rr", "x_vvvv"):
        src[f"hull.{key}"] = "Yoshimura & Masumoto (2012, MARSIM) surge terms"
    # resistance at the service speed: ITTC 1957 friction line, Mumford wetted surface
    re = speed_mps * L / NU
    c_f = 0.075 / (math.log10(re) - 2) ** 2
    c_t = 1.2 * c_f + 0.0002
    wetted = 1.7 * L * d + volume / d
    hull["r_0"] = wetted * c_t / (L * d)
    src["hull.r_0"] = (f"ITTC-1957 C_F at Re={re:.3g}, 1+k=1.2, C_A=0.0002, Mumford S={wetted:.0f} m^2")
    # propeller and rudder
    cp = cb / 0.98
    lam = span ** 2 / area
    prop = Propeller(diameter_m=dia, t_p=0.5 * cp - 0.12, w_p0=0.5 * cb - 0.05,
                     k_0=0.2931, k_1=-0.2753, k_2=-0.1385, x_p_nd=-0.5, wake_model="exp",
                     revolutions_rps=None)
    src.update({
        "propeller.diameter_m": INPUTS["propeller_diameter_m"][1],
        "propeller.t_p": "0.5 C_p - 0.12 (single screw), C_p = C_b/0.98",
        "propeller.w_p0": "Taylor 0.5 C_b - 0.05 (single screw)",
        "propeller.k_0": "KVLCC2 K_T polynomial (Yasukawa & Yoshimura 2015) as placeholder",
        "propeller.k_1": "KVLCC2 placeholder", "propeller.k_2": "KVLCC2 placeholder",
        "propeller.x_p_nd": "Kijima -0.5",
        "propeller.wake_model": "w_P0 exp(-4 beta_P^2), Hirano/Kijima wake in manoeuvring",
        "propeller.revolutions_rps": "null: self-propulsion at principal.service_speed_mps",
    })
    rud = Rudder(area_m2=area, span_m=span,
                 t_r=1 - (0.28 * cb + 0.55), a_h=0.627 * cb - 0.153, x_h_nd=-(0.4 + 0.1 * cb),
                 x_r_nd=-0.5, gamma_r_neg=-22.2 * cbl ** 2 + 0.02 * cbl + 0.68,
                 gamma_r_pos=-22.2 * cbl ** 2 + 0.02 * cbl + 0.68, l_r_nd=-0.9,
                 epsilon=-156.2 * cbl ** 2 + 41.6 * cbl - 1.76, kappa=0.55 - 0.8 * cbl,
                 f_alpha=6.13 * lam / (lam + 2.25))
    src.update({
        "rudder.area_m2": INPUTS["rudder_area_m2"][1], "rudder.span_m": INPUTS["rudder_span_m"][1],
        "rudder.t_r": "1 - t_R = 0.28 C_b + 0.55, Kijima",
        "rudder.a_h": "0.627 C_b - 0.153, Quadvlieg (2013, PhD thesis TU Delft)",
        "rudder.x_h_nd": "-(0.4 + 0.1 C_b), empirical", "rudder.x_r_nd": "-0.5, rudder at the stern",
        "rudder.gamma_r_neg": "-22.2 (C_b B/L)^2 + 0.02 C_b B/L + 0.68, empirical",
        "rudder.gamma_r_pos": "same formula, both signs",
        "rudder.l_r_nd": "-0.9, attributed to Yasukawa in public MMG codes",
        "rudder.epsilon": "Kijima (1990) -156.2 (C_b B/L)^2 + 41.6 C_b B/L - 1.76",
        "rudder.kappa": "0.55 - 0.8 C_b B/L, empirical",
        "rudder.f_alpha": f"Fujii & Tsuda (1961) 6.13 Lambda/(Lambda + 2.25), Lambda = {lam:.3f}",
    })
    principal = Principal(length_m=L, beam_m=B, draft_m=d, volume_m3=volume, x_g_m=x_g,
                          block_coefficient=cb, rho_kg_m3=RHO, k_zz_over_l=0.25,
                          service_speed_mps=speed_mps,
                          length_overall_m=INPUTS["length_overall_m"][0])
    src.update({f"principal.{k}": v[1] for k, v in INPUTS.items() if k in
                ("length_m", "beam_m", "draft_m", "block_coefficient", "x_g_m", "length_overall_m")})
    src["principal.volume_m3"] = INPUTS["displacement_t"][1]
    src["principal.k_zz_over_l"] = "0.25 L, usual merchant-ship value (KVLCC2's in Yasukawa & Yoshimura 2015)"
    src["principal.service_speed_mps"] = "DECISION: 7.2 m/s, the paper's initial speed (docs/vessels.md)"
    src["principal.rho_kg_m3"] = "sea water"
    wind = Windage(frontal_area_m2=800.0, lateral_area_m2=4000.0, centroid_forward_m=0.0,
                   c_dt=0.85, c_dl_bow=0.65, c_dl_stern=0.55, delta_b=0.40)
    src.update({
        "windage.frontal_area_m2": "ASSUMED, middle of an estimated 700-900 m^2 (L_oa, freeboard, superstructure)",
        "windage.lateral_area_m2": "ASSUMED, middle of an estimated 3500-4500 m^2",
        "windage.centroid_forward_m": "ASSUMED at midship",
        "windage.c_dt": "Blendermann (1994) 'cargo vessel, loaded' row as given in MSS",
        "windage.c_dl_bow": "Blendermann 'cargo vessel, loaded'",
        "windage.c_dl_stern": "Blendermann 'cargo vessel, loaded'",
        "windage.delta_b": "Blendermann 'cargo vessel, loaded'",
        "servo.angle_max_deg": "paper: +-35 deg", "servo.rate_max_deg_s": "paper: +-5 deg/s",
    })
    params = VesselParams(name="yupeng", principal=principal, added_mass=am, hull=Hull(**hull),
                          propeller=prop, rudder=rud, windage=wind,
                          servo=ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0))
    return params, src


def apply_knobs(base: VesselParams, factors: np.ndarray) -> VesselParams:
    """Scale N_R', N_v', f_alpha, N_r|r|' and Y_v|v|' by the given factors."""
    h, r = base.hull, base.rudder
    return with_changes(base,
                        hull={"n_r": h.n_r * factors[0], "n_v": h.n_v * factors[1],
                              "n_rabsr": h.n_rabsr * factors[3],
                              "y_vabsv": h.y_vabsv * factors[4]},
                        rudder={"f_alpha": r.f_alpha * factors[2]})


def try_evaluate(params: VesselParams, dt_s: float = DT_S) -> dict[str, float] | None:
    """evaluate(), or None when a manoeuvre does not complete."""
    try:
        return evaluate(params, dt_s)
    except RuntimeError:
        return None


def evaluate(params: VesselParams, dt_s: float = DT_S) -> dict[str, float]:
    """10/10 zigzag (stbd first) overshoots and the 35 deg stbd tactical diameter."""
    z = zigzag(params, 10.0, "starboard", dt_s=dt_s, executions=2)
    t = turning_circle(params, 35.0, "starboard", dt_s=dt_s, heading_change_deg=200.0)
    return {"os1_deg": z.first_overshoot_deg, "os2_deg": z.second_overshoot_deg,
            "dt_over_L": t.tactical_diameter_over_L, "ad_over_L": t.advance_over_L}


def residuals(metrics: dict[str, float] | None) -> np.ndarray:
    """Relative errors (conformity shortfalls, paper Eq. 4) of the three targets."""
    if metrics is None:                   # manoeuvre failed (e.g. course-unstable spiral)
        return np.array([10.0, 10.0, 10.0])
    return np.array([(metrics["os1_deg"] - TARGET_OS1_DEG) / TARGET_OS1_DEG,
                     (metrics["os2_deg"] - TARGET_OS2_DEG) / TARGET_OS2_DEG,
                     DT_WEIGHT * (metrics["dt_over_L"] - TARGET_DT_L) / TARGET_DT_L])


def search(base: VesselParams, samples: int = SEARCH_SAMPLES, seed: int = SEARCH_SEED,
           verbose: bool = True) -> np.ndarray:
    """Seeded uniform random search in SEARCH_BOX; returns the best factors (start for calibrate).

    The zigzag overshoots are piecewise smooth in the knobs (rudder switching is detected
    at step ends), so a global look first keeps Gauss-Newton out of poor local minima.
    """
    rng = np.random.default_rng(seed)
    lo = np.array([b[0] for b in SEARCH_BOX])
    hi = np.array([b[1] for b in SEARCH_BOX])
    best_x, best_cost = np.ones(len(KNOBS)), float(residuals(try_evaluate(base)) @ residuals(try_evaluate(base)))
    for _ in range(samples):
        x = lo + (hi - lo) * rng.random(len(KNOBS))
        res = residuals(try_evaluate(apply_knobs(base, x)))
        cost = float(res @ res)
        if cost < best_cost:
            best_x, best_cost = x, cost
    if verbose:
        print(f"search: best factors {np.round(best_x, 4).tolist()} cost {best_cost:.4g}", file=sys.stderr)
    return best_x


def calibrate(base: VesselParams, iterations: int = 12, verbose: bool = True,
              x0: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Bounded Gauss-Newton (Levenberg-damped) least squares over the knob factors.

    Returns:
        (factors, metrics of the calibrated model).
    """
    x = np.ones(len(KNOBS)) if x0 is None else np.array(x0, dtype=float)
    lo = np.array([b[0] for b in KNOB_BOUNDS])
    hi = np.array([b[1] for b in KNOB_BOUNDS])
    m = evaluate(apply_knobs(base, x))
    res = residuals(m)
    lam = 1e-2
    x_start = x.copy()
    for it in range(iterations):
        jac = np.zeros((len(res), len(x)))
        for i in range(len(x)):
            step = 0.02 if x[i] + 0.02 <= hi[i] else -0.02
            xp = x.copy()
            xp[i] += step
            jac[:, i] = (residuals(try_evaluate(apply_knobs(base, xp))) - res) / step
        # small prior pulling factors to 1 keeps the under-determined system well posed
        prior = 0.02
        a = jac.T @ jac + (lam + prior ** 2) * np.eye(len(x))
        g = jac.T @ res + prior ** 2 * (x - x_start)
        x_new = np.clip(x - np.linalg.solve(a, g), lo, hi)
        m_new = try_evaluate(apply_knobs(base, x_new))
        res_new = residuals(m_new)
        if res_new @ res_new < res @ res:
            x, m, res, lam = x_new, m_new, res_new, lam * 0.3
        else:
            lam *= 10.0
        if verbose:
            print(f"iter {it}: factors {np.round(x, 4).tolist()} metrics "
                  f"{ {k: round(float(v), 3) for k, v in m.items()} } |res| {math.sqrt(res @ res):.4f}",
                  file=sys.stderr)
        if math.sqrt(res @ res) < 1e-3:
            break
    return x, m


def _fmt(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def render_yaml(params: VesselParams, sources: dict[str, str], factors: np.ndarray,
                base: VesselParams, metrics: dict[str, float]) -> str:
    """The vessel file, every number with its source as a comment."""
    lines = [
        "# Yupeng (Dalian Maritime University training ship), MMG model estimated from empirical",
        "# formulas and calibrated (docs/vessels.md). GENERATED by tools/calibrate_yupeng.py; do not",
        "# edit by hand, rerun the tool. Calibration targets: 10/10 zigzag 4.3 / 8.9 deg",
        f"# (real ship, paper 2.3) and 35 deg tactical diameter {TARGET_DT_L} L; step {DT_S} s.",
        "# Calibrated (factor x estimate): "
        + ", ".join(f"{k} x{f:.4f}" for k, f in zip(KNOBS, factors)),
        "# Result: 10/10 OS1/OS2 = {os1_deg:.2f}/{os2_deg:.2f} deg, 35 deg AD/DT = {ad_over_L:.2f}/"
        "{dt_over_L:.2f} L".format(**metrics),
        f"name: {params.name}",
    ]
    calibrated = {"hull.n_r": 0, "hull.n_v": 1, "rudder.f_alpha": 2, "hull.n_rabsr": 3, "hull.y_vabsv": 4}
    for section in ("principal", "added_mass", "hull", "propeller", "rudder", "windage", "servo"):
        lines.append(f"{section}:")
        obj = getattr(params, section)
        for f in dataclasses.fields(obj):
            key = f"{section}.{f.name}"
            value = getattr(obj, f.name)
            note = sources.get(key, "default of sim_bridge.vessel")
            if key in calibrated:
                est = getattr(getattr(base, section), f.name)
                note = f"CALIBRATED x{factors[calibrated[key]]:.4f} of estimate {est:.6g}: {note}"
            lines.append(f"  {f.name}: {_fmt(value)}  # {note}")
    lines.append("notes: >-")
    lines.append("  Speed decision: service speed 7.2 m/s (the paper's simulations start at u = 7.2 m/s;")
    lines.append("  Table 1 says 7.2 kn). n_P is solved for self-propulsion at principal.service_speed_mps.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, help="write the calibrated vessel file here")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--samples", type=int, default=SEARCH_SAMPLES, help="random-search samples")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    base, sources = estimate()
    m0 = evaluate(base)
    print(f"estimated model: {m0}", file=sys.stderr)
    start = search(base, args.samples)
    factors, metrics = calibrate(base, args.iterations, x0=start)
    params = apply_knobs(base, factors)
    result = {"estimate": m0, "calibrated": metrics,
              "factors": dict(zip(KNOBS, [float(f) for f in factors])),
              "conformity_os1": 1 - abs(metrics["os1_deg"] - TARGET_OS1_DEG) / TARGET_OS1_DEG,
              "conformity_os2": 1 - abs(metrics["os2_deg"] - TARGET_OS2_DEG) / TARGET_OS2_DEG}
    print(json.dumps(result, indent=None if args.json else 2))
    if args.write:
        args.write.write_text(render_yaml(params, sources, factors, base, metrics))
        print(f"wrote {args.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
