#!/usr/bin/env python3
"""Reproduce docs/results.md: the paper's two experiments, side by side with baselines.

    .venv/bin/python tools/results.py --out out/results        # about a minute on 2 cores

Writes out/results/results.md (the tables pasted into docs/results.md), compare plots and
each run's metrics.json / track.csv / report.png.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.lockstep import run_lockstep  # noqa: E402
from hil.metrics import score  # noqa: E402
from hil.report import plot_compare, write_run  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASELINE = [("controller.guidance.law", "ilos"), ("controller.heading.law", "pid")]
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

EXPERIMENTS: dict[str, list[tuple[str, list[tuple[str, Any]]]]] = {
    "paper_prediction": [
        ("default n=40", []),
        ("default n=0", [("controller.guidance.prediction_steps", 0)]),
        ("default literal n=40", [("controller.guidance.prediction_mode", "literal")]),
        ("paper n=40", PAPER),
        ("paper n=0", PAPER + [("controller.guidance.prediction_steps", 0)]),
        ("paper literal n=40", PAPER + [("controller.guidance.prediction_mode", "literal")]),
        ("ILOS+PID", BASELINE),
        ("default, turn-sized wheel-over n=40", WHEEL_OVER),
        ("default, turn-sized wheel-over n=0", WHEEL_OVER + [("controller.guidance.prediction_steps", 0)]),
    ],
    "paper_observer": [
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
    ],
}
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
    args = ap.parse_args()
    out = Path(args.out)
    jobs = [(s, n, sets) for s, variants in EXPERIMENTS.items() for n, sets in variants]
    results: dict[str, dict[str, tuple[Any, dict]]] = {s: {} for s in EXPERIMENTS}
    with ProcessPoolExecutor(args.jobs) as ex:
        for scen, name, result, metrics in ex.map(_run, jobs):
            results[scen][name] = (result, metrics)
            slug = "".join(c if c.isalnum() or c in "-." else "_" for c in name)
            write_run(result, metrics, out / scen / slug)
    lines = []
    for scen, variants in EXPERIMENTS.items():
        lines.append(f"### {scen}\n")
        lines.append("| variant | " + " | ".join(COLUMNS) + " |")
        lines.append("|" + " --- |" * (len(COLUMNS) + 1))
        for name, _ in variants:
            m = results[scen][name][1]
            lines.append(f"| {name} | " + " | ".join(fmt(m[c]) for c in COLUMNS) + " |")
        lines.append("")
        plot_compare([(n, results[scen][n][0]) for n, _ in variants], out / f"{scen}_compare.png")
    lines.append("### PESO / LESO ratios on paper_observer (paper: TEEF 0.70, TEER 0.81)\n")
    lines.append("| pair | TEEF ratio | TEER ratio |")
    lines.append("| --- | --- | --- |")
    for a, b in PAIRS:
        ma, mb = results["paper_observer"][a][1], results["paper_observer"][b][1]
        if max(ma["teef"], mb["teef"]) > DIVERGED_TEEF:
            which = a if ma["teef"] > DIVERGED_TEEF else b
            lines.append(f"| {a} / {b} | - ({which} diverged) | - |")
            continue
        lines.append(f"| {a} / {b} | {ma['teef'] / mb['teef']:.3f} | {ma['teer'] / mb['teer']:.3f} |")
    text = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    (out / "results.json").write_text(json.dumps(
        {s: {n: m for n, (_, m) in v.items()} for s, v in results.items()}, indent=2, default=str))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
