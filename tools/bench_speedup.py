"""The largest free-running SITL speed that still agrees with lockstep: `hil_max_speedup`.

    python tools/bench_speedup.py [--speeds 15,25,50,75,100,150,200] [--scenario FILE]   (prints JSON)
    python tools/bench.py --json --only hil_max_speedup

The paper's mission (configs/scenarios/paper_prediction.yaml, about 3230 s of ship time) runs
once in lockstep (one process, ~15 s), then free-running over the real links (`hil run
--speed S`: two processes, MAVLink UDP + DroneCAN udp_multicast) at each speed in turn, from
the slowest, until one fails. A speed passes when, against lockstep,

- max overshoot and xte rms (all legs) are within 2 % or 1 m, whichever is larger,
- rudder rms is within 2 %, the same waypoints are reached, and
- fewer than 0.5 % of the autopilot's control steps were late (dt > 1.5 periods).

TEEF and TEER are reported beside (they are noise-sensitive: 2-4 % apart at 12x).
Cost: one SITL run per speed tried, 3230 s / speed of wall time plus ~10 s of start-up each:
about 6 minutes for 15, 25 and 50x, more when more speeds pass; the machine's load changes
the answer (reported with it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hil.lockstep import run_lockstep  # noqa: E402
from hil.metrics import score  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sitl import SitlError, run_sitl  # noqa: E402

SCENARIO = REPO / "configs" / "scenarios" / "paper_prediction.yaml"
SPEEDS = (15.0, 25.0, 50.0, 75.0, 100.0, 150.0, 200.0)
REL = 0.02                  # 2 %
ABS_M = 1.0                 # or 1 m, for lengths
MAX_LATE_FRACTION = 0.005   # 0.5 % of control steps


def compare(sitl: dict[str, Any], lock: dict[str, Any]) -> dict[str, Any]:
    """The pass/fail judgement of one free-running run against lockstep (module doc).

    Args:
        sitl: metrics.json of the free-running run (with its `sitl` section). lock: lockstep's.
    Returns:
        {"pass": bool, "why": [reasons it failed], "diff": {metric: sitl - lock}, "late_fraction"}.
    """
    why: list[str] = []
    diff: dict[str, float | None] = {}
    for key, abs_tol in (("max_overshoot_m", ABS_M), ("xte_rms_m", ABS_M), ("rudder_rms_deg", 0.0),
                         ("teef", None), ("teer", None)):
        a, b = sitl.get(key), lock.get(key)
        if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
            diff[key] = None
            if abs_tol is not None:
                why.append(f"{key}: {a} vs {b}")
            continue
        diff[key] = a - b
        if abs_tol is not None and abs(a - b) > max(REL * abs(b), abs_tol):
            why.append(f"{key}: {a:.4g} vs lockstep {b:.4g}")
    if sitl.get("waypoints_reached") != lock.get("waypoints_reached"):
        why.append(f"waypoints {sitl.get('waypoints_reached')} vs {lock.get('waypoints_reached')}")
    ctl = (sitl.get("sitl") or {}).get("autopilot_control") or {}
    steps = ctl.get("steps") or 0
    late = ctl.get("late", 0) / steps if steps else 1.0
    if late >= MAX_LATE_FRACTION:
        why.append(f"late control steps {100 * late:.2f} %")
    return {"pass": not why, "why": why, "diff": diff, "late_fraction": late}


def max_speedup(speeds: tuple[float, ...] = SPEEDS, scenario_path: Path = SCENARIO,
                keep_going: bool = False) -> dict[str, Any]:
    """Try the speeds in increasing order; `hil_max_speedup` is the last that passed before the
    first failure (0: none). keep_going: run every speed anyway (a table of all of them)."""
    scenario = load_scenario(scenario_path)
    load_before = os.getloadavg()[0]
    lock = score(run_lockstep(scenario))
    best = 0.0
    tried: dict[str, Any] = {}
    for speed in sorted(speeds):
        t0 = time.monotonic()
        with tempfile.TemporaryDirectory() as tmp:
            try:
                result = run_sitl(scenario, Path(tmp), speed=speed)
            except SitlError as err:
                tried[f"{speed:g}"] = {"pass": False, "why": [str(err)[:300]]}
                if keep_going:
                    continue
                break
            metrics = score(result)
            metrics["sitl"] = result.sitl
        verdict = compare(metrics, lock)
        verdict["wall_s"] = round(time.monotonic() - t0, 1)
        verdict["load_avg_1min"] = round(os.getloadavg()[0], 2)
        tried[f"{speed:g}"] = verdict
        if not verdict["pass"]:
            if keep_going:
                continue
            break
        if all(v["pass"] for v in tried.values()):
            best = speed
    return {"hil_max_speedup": best, "hil_speedup_runs": tried,
            "hil_speedup_load_avg_1min_before": round(load_before, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default=",".join(f"{s:g}" for s in SPEEDS))
    ap.add_argument("--scenario", default=str(SCENARIO))
    ap.add_argument("--all", action="store_true", help="run every speed, also after a failure")
    args = ap.parse_args(argv)
    speeds = tuple(float(s) for s in args.speeds.split(","))
    print(json.dumps(max_speedup(speeds, Path(args.scenario), keep_going=args.all)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
