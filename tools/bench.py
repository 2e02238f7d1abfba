#!/usr/bin/env python3
"""Micro-benchmarks: `python tools/bench.py --json` prints ONE JSON object.

Registry: BENCHMARKS is a list of (key, fn); each fn returns a dict of JSON-able values
(its main number under `key`, plus any context such as the step it used). To add a
benchmark (`controller_step_us`, `can_latency_p50_ms`, ...) write a function and append it.
Keys in OPT_IN run only when named with --only: `hil_max_speedup` runs the paper's
mission once in lockstep and then free-running SITL at 25, 50, 75, 100x ... until one
disagrees with lockstep (tools/bench_speedup.py; about 4-6 minutes of wall time).
Wall-clock timing is fine here: tools/ is outside the simulated-time core.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

SIM_STEP_S = 0.1      # the plant step in SITL (10 Hz lockstep with the controller)


def bench_sim_real_time_factor() -> dict[str, object]:
    """Simulated seconds per wall second: Yupeng, wind + waves + current on, dt = 0.1 s, one core."""
    from sim_bridge.environment import (CurrentConfig, Environment, EnvironmentConfig, WaveConfig,
                                        WindConfig)
    from sim_bridge.mmg import ShipState
    from sim_bridge.simulator import VesselSimulator
    from sim_bridge.vessel import load_vessel

    params = load_vessel(ROOT / "configs" / "vessels" / "yupeng.yaml")
    cfg = EnvironmentConfig(wind=WindConfig(enabled=True, gust_std_mps=1.0),
                            waves=WaveConfig(enabled=True), current=CurrentConfig(enabled=True))
    steps = 20000
    best = math.inf
    for _ in range(3):
        sim = VesselSimulator(params, Environment(cfg, np.random.default_rng(1)),
                              ShipState(u_mps=7.2), SIM_STEP_S)
        cmds = [math.radians(10.0) * math.sin(0.01 * k * SIM_STEP_S) for k in range(steps)]
        t0 = time.perf_counter()
        for c in cmds:
            sim.step(c)
        best = min(best, time.perf_counter() - t0)
    return {"sim_real_time_factor": round(steps * SIM_STEP_S / best, 1), "sim_step_s": SIM_STEP_S,
            "sim_step_us": round(best / steps * 1e6, 2)}


def bench_controller_step() -> dict[str, object]:
    from hil.bench import controller_step_us

    return controller_step_us()


def bench_can() -> dict[str, object]:
    """Command -> Status through both codecs, and the bare python-can round trip beside it."""
    from tools.bench_can import bare_roundtrip, bench_can_latency

    return {**bench_can_latency(), **bare_roundtrip()}


def bench_e2e() -> dict[str, object]:
    """Nav sample over MAVLink -> rudder command on CAN, through the real autopilot process."""
    from tools.bench_e2e import bench_e2e_latency

    return bench_e2e_latency()


def bench_speedup() -> dict[str, object]:
    from tools.bench_speedup import max_speedup

    return max_speedup()


def bench_campaign() -> dict[str, object]:
    """Campaign throughput on the paper's mission, 1 and 2 workers (hil/bench.py)."""
    from hil.bench import campaign_throughput

    return campaign_throughput()


BENCHMARKS: list[tuple[str, Callable[[], dict[str, object]]]] = [
    ("sim_real_time_factor", bench_sim_real_time_factor),
    ("controller_step_us", bench_controller_step),
    ("can_latency_p50_ms", bench_can),
    ("e2e_latency_p50_ms", bench_e2e),
    ("campaign_sim_hours_per_wall_minute", bench_campaign),
    ("hil_max_speedup", bench_speedup),
]
OPT_IN = {"hil_max_speedup"}          # expensive: only with --only (module doc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--only", nargs="*", help="run only these keys")
    args = ap.parse_args(argv)
    out: dict[str, object] = {}
    for key, fn in BENCHMARKS:
        if (args.only and key not in args.only) or (not args.only and key in OPT_IN):
            continue
        out.update(fn())
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:<24} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
