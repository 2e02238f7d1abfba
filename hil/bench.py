"""Benchmarks of the controller (called by tools/bench.py)."""
from __future__ import annotations

import math
import statistics
import time

from autopilot.control.path_controller import PathController, controller_config
from autopilot.types import NavState, Waypoint

TABLE2 = [(0.0, 0.0), (1000.0, 0.0), (3000.0, 2000.0), (6000.0, 2000.0), (8000.0, 5000.0),
          (19000.0, 5000.0)]


def controller_step_us(repeats: int = 3000) -> dict[str, float]:
    """Median wall time of one PathController.update (guidance with n = 40 + ADRC) [us].

    The ship moves along the first leg, 30 m off it, so that prediction, switching checks
    and the observer all run as in a mission.
    """
    ctl = PathController(controller_config({"preset": "default",
                                            "guidance": {"prediction_steps": 40}}))
    ctl.set_path([Waypoint(n, e) for n, e in TABLE2])
    times = []
    nav0 = NavState(0.0, 0.0, 30.0, 0.05, 7.2, 0.04, yaw_rate_rad_s=0.001)
    ctl.reset(nav0, 0.0)
    for i in range(repeats):
        nav = NavState(0.1 * i, 0.72 * i % 900.0, 30.0, 0.05 + 0.01 * math.sin(i / 50), 7.2, 0.04,
                       yaw_rate_rad_s=0.001)
        t0 = time.perf_counter()
        ctl.update(nav, 0.01, 0.1)
        times.append(time.perf_counter() - t0)
    return {"controller_step_us": statistics.median(times) * 1e6,
            "controller_step_p99_us": sorted(times)[int(0.99 * len(times))] * 1e6}


PAPER_SCENARIO = "configs/scenarios/paper_prediction.yaml"


def _warm_worker() -> None:
    """Import the lockstep stack on a worker, so that no timed run pays for it."""
    import hil.lockstep  # noqa: F401
    import hil.metrics  # noqa: F401
    import hil.scenario  # noqa: F401


def campaign_throughput(runs: int = 8, workers: tuple[int, ...] = (1, 2)) -> dict[str, object]:
    """Simulated hours per wall minute of a campaign of the paper's mission, per cluster size.

    Each size gets a fresh embedded LocalCluster (processes, one thread each, as
    `hil campaign` uses), warmed up, then `runs` lockstep runs of paper_prediction.yaml
    (seeds 1..runs, the default preset) through the campaign's own `execute_run`; timed from
    the first submission to the last result (cluster start-up reported apart).
    """
    import os

    from hil.campaign import RunTask
    from hil.campaign_runner import dask_client, execute_run, iter_dask

    load_before = os.getloadavg()[0]
    out: dict[str, object] = {"campaign_runs": runs, "campaign_scenario": PAPER_SCENARIO}
    # reference: one run in this process, no Dask (what one core gives)
    ref = execute_run(RunTask("bench-inline", PAPER_SCENARIO, ("seed=1",)))
    out["campaign_inline_run_wall_s"] = round(ref["run_wall_s"], 2)
    out["campaign_inline_sim_hours_per_wall_minute"] = round(
        ref["sim_time_s"] / 3600.0 / (ref["run_wall_s"] / 60.0), 1)
    rate: dict[int, float] = {}
    for n in workers:
        tasks = [RunTask(f"bench-{n}-{s}", PAPER_SCENARIO, (f"seed={s}",))
                 for s in range(1, runs + 1)]
        t0 = time.perf_counter()
        with dask_client(None, n) as client:
            client.run(_warm_worker)
            t1 = time.perf_counter()
            rows = [row for _, row in iter_dask(client, tasks)]
            wall = time.perf_counter() - t1
        failed = [r["error"] for r in rows if r["status"] != "ok"]
        if failed:
            raise RuntimeError(f"campaign benchmark: {len(failed)} runs failed: {failed[0]}")
        sim_h = sum(r["sim_time_s"] for r in rows) / 3600.0
        rate[n] = sim_h / (wall / 60.0)
        # what the runs would give with n cores to themselves: sim hours per CPU minute x n
        cpu_min = sum(r["run_cpu_s"] for r in rows) / 60.0
        out[f"campaign_cpu_bound_sim_hours_per_wall_minute_{n}w"] = round(n * sim_h / cpu_min, 1)
        out[f"campaign_sim_hours_per_wall_minute_{n}w"] = round(rate[n], 1)
        out[f"campaign_wall_s_{n}w"] = round(wall, 2)
        out[f"campaign_cluster_start_s_{n}w"] = round(t1 - t0, 2)
        out[f"campaign_run_wall_s_median_{n}w"] = round(
            statistics.median(r["run_wall_s"] for r in rows), 2)
        # CPU time of a run well below its wall time: the cores were shared (other processes)
        out[f"campaign_run_cpu_s_median_{n}w"] = round(
            statistics.median(r["run_cpu_s"] for r in rows), 2)
    best = max(workers)
    out["campaign_sim_hours_per_wall_minute"] = round(rate[best], 1)
    out["campaign_workers"] = best
    if 1 in rate and best > 1:
        out[f"campaign_scaling_1_to_{best}_workers"] = round(rate[best] / rate[1], 2)
    out["load_avg_1min_before"] = round(load_before, 2)
    out["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    return out
