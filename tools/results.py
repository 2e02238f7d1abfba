#!/usr/bin/env python3
"""Reproduce docs/results.md: the paper's experiments, the planned track, the mission set.

    .venv/bin/python tools/results.py --out out/results              # the paper's missions
    .venv/bin/python tools/results.py --out out/results --missions 50  # + mission set, RTL
    .venv/bin/python tools/results.py --out out/results --only-missions --sweep   # rudder by heading
    .venv/bin/python tools/results.py --out out/results --only-missions --campaigns out/campaigns --rtl
        # the mission-set tables from the campaigns' journals (hil campaign
        # configs/campaigns/track_{paper,hard}.yaml --out out/campaigns/track_{paper,hard}), and RTL

The paper's experiments run as the paper's method ran before the planned track (`POLYLINE`:
the default preset on the polyline, as in docs/results.md) plus the planned-track rows. The
mission set (tools/mission_set.py) runs the generated missions of hil.missions under two
condition sets in four variants, and RTL from every leg of the paper's mission. Writes
out/results/results.md (the tables pasted into docs/results.md), compare plots, each run's
metrics.json / track.csv / report.png, and the mission-set tables and figures.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # hil, and tools.mission_set

from hil.lockstep import run_lockstep  # noqa: E402
from hil.metrics import score  # noqa: E402
from hil.report import plot_compare, write_run  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASELINE = [("controller.guidance.law", "ilos"), ("controller.heading.law", "pid")]
# The default preset as it was before the planned track: the polyline, Q = 0.1, a 30 s
# sideslip filter, the 0.07 rad/s heading loop (Kp 0.005, Kd 0.1414; the planned default has
# 0.1) and Eq. 23 on psi_d itself (no arranged transient)
POLYLINE = [("controller.guidance.track", "polyline"), ("controller.guidance.weight_future", 0.1),
            ("controller.guidance.sideslip_filter_s", 30.0), ("controller.heading.kp_per_s2", 0.005),
            ("controller.heading.kd_per_s", 0.1414), ("controller.heading.reference_rudder_deg", 0.0)]
PAPER_OBSERVER = [("controller.heading.observer_bandwidth_rad_s", None),
                  ("controller.heading.k1_per_s", 1.2), ("controller.heading.k2_per_s2", 0.48),
                  ("controller.heading.k3_per_s3", 0.64),
                  ("controller.heading.allow_unstable_observer", True)]
PAPER = [("controller.preset", "paper")]
NO_NOISE = [("sensors", {})]
# circles of acceptance sized by each turn as the wheel-over distance R tan(|turn|/2)
WHEEL_OVER = [("controller.guidance.wheel_over_turn_radius_m", 2100.0),
              ("controller.guidance.prediction_step_s", 1.25)]
# Inside its linear zone |e| < dz the PESO is a LESO with every gain multiplied by
# c = dz^(-2/3); with the paper's gains, h = 0.1 s and the automatic zone dz = 2 (h k1)^1.5:
_C = (2.0 * (0.1 * 1.2) ** 1.5) ** (-2.0 / 3.0)
LESO_AT_PESO_GAINS = [("controller.heading.observer_bandwidth_rad_s", None),
                      ("controller.heading.k1_per_s", 1.2 * _C), ("controller.heading.k2_per_s2", 0.48 * _C),
                      ("controller.heading.k3_per_s3", 0.64 * _C), ("controller.heading.observer", "leso")]

_PAPER_PREDICTION = [
    ("default n=40", []),
    ("default n=0", [("controller.guidance.prediction_steps", 0)]),
    ("default literal n=40", [("controller.guidance.prediction_mode", "literal")]),
    ("paper n=40", PAPER),
    ("paper n=0", PAPER + [("controller.guidance.prediction_steps", 0)]),
    ("paper literal n=40", PAPER + [("controller.guidance.prediction_mode", "literal")]),
    ("ILOS+PID", BASELINE),
    ("default, turn-sized wheel-over n=40", WHEEL_OVER),
    ("default, turn-sized wheel-over n=0", WHEEL_OVER + [("controller.guidance.prediction_steps", 0)]),
]
_PAPER_OBSERVER = [
    ("default LESO", []),
    ("default PESO", [("controller.heading.observer", "peso")]),
    ("default LESO w0=0.4", [("controller.heading.observer_bandwidth_rad_s", 0.4)]),
    ("default PESO w0=0.4", [("controller.heading.observer_bandwidth_rad_s", 0.4),
                             ("controller.heading.observer", "peso")]),
    ("default PD, paper ESO, LESO", PAPER_OBSERVER + [("controller.heading.observer", "leso")]),
    ("default PD, paper ESO, PESO", PAPER_OBSERVER + [("controller.heading.observer", "peso")]),
    ("paper LESO", PAPER + [("controller.heading.observer", "leso")]),
    ("paper PESO", PAPER),
    ("ILOS+PID", BASELINE),
    ("no noise: default LESO", NO_NOISE),
    ("no noise: default PESO", NO_NOISE + [("controller.heading.observer", "peso")]),
    ("no noise: default PD, paper ESO, LESO", NO_NOISE + PAPER_OBSERVER
     + [("controller.heading.observer", "leso")]),
    ("no noise: default PD, paper ESO, PESO", NO_NOISE + PAPER_OBSERVER
     + [("controller.heading.observer", "peso")]),
    ("default PD, LESO at PESO in-zone gains", LESO_AT_PESO_GAINS),
    ("no noise: default PD, LESO at PESO in-zone gains", NO_NOISE + LESO_AT_PESO_GAINS),
]


def _paper_method(sets: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
    """The default preset's rows on the polyline as before the planned track; `paper` rows as is."""
    return sets if sets[:1] == PAPER else POLYLINE + sets


# the planned track on the paper's missions: the new default, n = 0, ILOS+PID on it
PLANNED = [("planned default n=40", []), ("planned n=0", [("controller.guidance.prediction_steps", 0)]),
           ("planned, held-rudder prediction", [("controller.guidance.prediction_rudder", "held")]),
           ("planned ILOS+PID", BASELINE)]
EXPERIMENTS: dict[str, list[tuple[str, list[tuple[str, Any]]]]] = {
    "paper_prediction": [(n, _paper_method(v)) for n, v in _PAPER_PREDICTION],
    "paper_observer": [(n, _paper_method(v)) for n, v in _PAPER_OBSERVER],
}
PLANNED_ON = ("paper_prediction", "paper_observer")
TRACK_COLUMNS = ("turn_dev_max_m", "straight_xte_rms_m", "straight_xte_max_m", "startup_dev_max_m",
                 "polyline_overshoot_max_m", "rudder_at_limit_fraction", "mission_rudder_rms_deg",
                 "waypoints_passed", "mission_time_s")
COLUMNS = ("max_overshoot_m", "xte_rms_m", "xte_max_m", "rudder_saturated_fraction",
           "rudder_rms_deg", "teef", "teer", "waypoints_reached")
PAIRS = [("default PESO", "default LESO"), ("default PESO w0=0.4", "default LESO w0=0.4"),
         ("default PD, paper ESO, PESO", "default PD, paper ESO, LESO"), ("paper PESO", "paper LESO"),
         ("no noise: default PESO", "no noise: default LESO"),
         ("no noise: default PD, paper ESO, PESO", "no noise: default PD, paper ESO, LESO"),
         ("default PD, paper ESO, PESO", "default PD, LESO at PESO in-zone gains"),
         ("no noise: default PD, paper ESO, PESO", "no noise: default PD, LESO at PESO in-zone gains")]
DIVERGED_TEEF = 1.0     # rad/s^2: an observer error this large means the observer diverged


def _run(job: tuple[str, str, list]) -> tuple[str, str, Any, dict]:
    scen, name, sets = job
    result = run_lockstep(load_scenario(ROOT / "configs/scenarios" / f"{scen}.yaml", sets))
    return scen, name, result, score(result)


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}".rstrip("0").rstrip(".")
    return str(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/results")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--missions", type=int, default=0,
                    help="also run the mission set of this many generated missions (and RTL)")
    ap.add_argument("--only-missions", action="store_true", help="skip the paper's missions")
    ap.add_argument("--campaigns", default=None,
                    help="folder holding the track_paper / track_hard campaigns: their tables")
    ap.add_argument("--only", default=None, metavar="REGEX",
                    help="the paper's missions: only the rows whose name matches (a quick check)")
    ap.add_argument("--rtl", action="store_true", help="also RTL from every leg of the paper's mission")
    ap.add_argument("--rtl-default-only", action="store_true", help="RTL: the new default only")
    ap.add_argument("--sweep", action="store_true",
                    help="also the rudder a straight line needs by heading (both condition sets)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.only_missions:
        text = paper_experiments(out, args.jobs, args.only)
        (out / "results.md").write_text(text)
        print(text)
    if args.missions > 0:
        from tools.mission_set import run_mission_set, run_rtl_set

        text = run_mission_set(out / "missions", args.missions, args.jobs)
        text += run_rtl_set(out / "rtl", args.jobs)
        (out / "missions.md").write_text(text)
        print(text)
    if args.campaigns:
        from tools.mission_set import campaign_tables

        text = campaign_tables(Path(args.campaigns), out / "missions")
        (out / "campaigns.md").write_text(text)
        print(text)
    if args.rtl and args.missions <= 0:
        from tools.mission_set import run_rtl_set

        text = run_rtl_set(out / "rtl", args.jobs, args.rtl_default_only)
        (out / "rtl.md").write_text(text)
        print(text)
    if args.sweep:
        from tools.mission_set import run_heading_sweep

        text = run_heading_sweep(args.jobs)
        (out / "sweep.md").write_text(text)
        print(text)
    return 0


def paper_experiments(out: Path, jobs_n: int, only: str | None = None) -> str:
    """The paper's two missions: its method's rows (as before) and the planned-track rows.

    only: a regular expression; then only the rows whose name matches (and each mission's
    first row, the planned table's 'before'); the PESO/LESO ratios of the pairs present.
    """
    import re

    keep = (lambda name: True) if only is None else (lambda name: re.search(only, name) is not None)
    experiments = {s: [(n, v) for k, (n, v) in enumerate(variants) if k == 0 or keep(n)]
                   for s, variants in EXPERIMENTS.items()}
    planned = [(n, v) for n, v in PLANNED if keep(n)]
    jobs = [(s, n, sets) for s, variants in experiments.items() for n, sets in variants]
    jobs += [(s, n, sets) for s in PLANNED_ON for n, sets in planned]
    results: dict[str, dict[str, tuple[Any, dict]]] = {s: {} for s in EXPERIMENTS}
    with ProcessPoolExecutor(jobs_n) as ex:
        for scen, name, result, metrics in ex.map(_run, jobs):
            results[scen][name] = (result, metrics)
            slug = "".join(c if c.isalnum() or c in "-." else "_" for c in name)
            write_run(result, metrics, out / scen / slug)
    lines = []
    for scen, variants in experiments.items():
        lines.append(f"### {scen}\n")
        lines.append("| variant | " + " | ".join(COLUMNS) + " |")
        lines.append("|" + " --- |" * (len(COLUMNS) + 1))
        for name, _ in variants:
            m = results[scen][name][1]
            lines.append(f"| {name} | " + " | ".join(fmt(m[c]) for c in COLUMNS) + " |")
        lines.append("")
        plot_compare([(n, results[scen][n][0]) for n, _ in variants], out / f"{scen}_compare.png")
    for scen in PLANNED_ON:
        before = EXPERIMENTS[scen][0][0]          # the default preset's first row: polyline
        rows = [(f"{before} (polyline, before)", results[scen][before][1])]
        rows += [(n, results[scen][n][1]) for n, _ in planned]
        lines.append(f"### {scen}: planned track (hil/track_metrics.py)\n")
        lines.append("| variant | " + " | ".join(TRACK_COLUMNS) + " | overshoot per turn | dev per turn |")
        lines.append("|" + " --- |" * (len(TRACK_COLUMNS) + 3))
        for name, m in rows:
            t = m["track"]
            per = ", ".join(fmt(x) for x in t["polyline_overshoot_per_turn"])
            dev = ", ".join(fmt(x["dev_max_m"]) for x in t["turn_dev_per_turn"])
            lines.append(f"| {name} | " + " | ".join(fmt(t[c]) for c in TRACK_COLUMNS) + f" | {per} | {dev} |")
        lines.append("")
        plot_compare([("polyline default", results[scen][before][0])]
                     + [(n, results[scen][n][0]) for n, _ in planned], out / f"{scen}_planned_compare.png")
    lines.append("### PESO / LESO ratios on paper_observer (paper: TEEF 0.70, TEER 0.81)\n")
    lines.append("| pair | TEEF ratio | TEER ratio |")
    lines.append("| --- | --- | --- |")
    for a, b in PAIRS:
        if a not in results["paper_observer"] or b not in results["paper_observer"]:
            continue                                 # a subset (--only) without this pair
        ma, mb = results["paper_observer"][a][1], results["paper_observer"][b][1]
        if max(ma["teef"], mb["teef"]) > DIVERGED_TEEF:
            which = a if ma["teef"] > DIVERGED_TEEF else b
            lines.append(f"| {a} / {b} | - ({which} diverged) | - |")
            continue
        lines.append(f"| {a} / {b} | {ma['teef'] / mb['teef']:.3f} | {ma['teer'] / mb['teer']:.3f} |")
    (out / "results.json").write_text(json.dumps(
        {s: {n: m for n, (_, m) in v.items()} for s, v in results.items()}, indent=2, default=str))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
