"""The mission-set evaluation of docs/results.md ("Mission set"), and RTL from every leg.

Called by `tools/results.py --missions N`. Every generated mission of hil.missions (seed 1)
runs in lockstep under each condition set and variant, in a process pool; each run is
scored by hil.track_metrics; the tables give p50 / p95 / max per variant.
"""
from __future__ import annotations

import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.configio import parse_sets
from autopilot.control.path_controller import PathController, controller_config, planned_track
from autopilot.control.presets import deep_merge
from autopilot.types import Waypoint
from hil.lockstep import run_lockstep
from hil.metrics import score
from hil.missions import MissionSetParams, generate_missions, mission_overrides
from hil.report import write_run
from hil.scenario import load_scenario
from sim_bridge.scenario import build_simulator, sense

ROOT = Path(__file__).resolve().parents[1]
SEED = 1
CONDITIONS = {"paper disturbances": "paper_prediction", "harder (current 1.5, wind 15)": "track_hard"}
VARIANTS: dict[str, list[str]] = {
    "new default": [],
    "new default, n = 0": ["controller.guidance.prediction_steps=0"],
    "heavy_weather preset": ["controller.preset=heavy_weather"],
    "polyline default (before)": ["controller.guidance.track=polyline",
                                  "controller.guidance.weight_future=0.1",
                                  "controller.guidance.sideslip_filter_s=30",
                                  "controller.heading.kp_per_s2=0.005",
                                  "controller.heading.kd_per_s=0.1414",
                                  "controller.heading.reference_rudder_deg=0"],
    "ILOS+PID on the planned track": ["controller.guidance.law=ilos", "controller.heading.law=pid"],
}
KEYS = ("turn_dev_max_m", "turn_dev_settled_max_m", "straight_xte_rms_m", "straight_xte_max_m", "polyline_overshoot_max_m",
        "corner_cut_max_m", "rudder_at_limit_fraction", "mission_rudder_rms_deg", "mission_time_s")
LIMIT_TARGET = 0.02                # rudder at its limit at most 2 % of the mission time


def _scenario(cond: str) -> Path:
    return ROOT / "configs" / "scenarios" / f"{CONDITIONS[cond]}.yaml"


def _run(job: tuple[str, str, int, list[str], Path | None]) -> tuple[str, str, int, dict[str, Any]]:
    cond, variant, k, sets, report_dir = job
    res = run_lockstep(load_scenario(_scenario(cond), parse_sets(sets + VARIANTS[variant])))
    m = score(res)
    if report_dir is not None:
        write_run(res, m, report_dir)
    t = m["track"]
    t["waypoints_total"] = len(res.scenario.waypoints) - 1
    return cond, variant, k, t


def distribution(values: list[float | None]) -> tuple[float, float, float] | None:
    """(p50, p95, max) of the values that exist, None when none does."""
    v = np.array([x for x in values if x is not None], dtype=float)
    if not v.size:
        return None
    return float(np.percentile(v, 50)), float(np.percentile(v, 95)), float(v.max())


def _fmt(x: float) -> str:
    if x == 0.0:
        return "0"
    # three significant figures below 100 (a p95 of 14.8 against a 15 m target must not
    # print as 15), whole numbers above
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def run_mission_set(out: Path, count: int, jobs: int) -> str:
    """Run the set, write per-run JSON, a table per condition set and a summary figure."""
    missions = generate_missions(MissionSetParams(count=count, seed=SEED))
    work = [(c, v, m.index, mission_overrides(m), out / CONDITIONS[c] / v.replace(" ", "_").replace(",", "")
             / m.name if m.index == 0 else None)
            for c in CONDITIONS for v in VARIANTS for m in missions]
    rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    with ProcessPoolExecutor(jobs) as ex:
        for cond, variant, k, t in ex.map(_run, work, chunksize=1):
            rows.setdefault((cond, variant), []).append({"mission": k, **t})
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.json").write_text(json.dumps({f"{c} | {v}": r for (c, v), r in rows.items()},
                                              indent=1, default=str))
    return mission_tables(rows, out / "summary.png", f"{count} generated missions (hil.missions, seed {SEED})")


# the campaign files' variant names (configs/campaigns/track_*.yaml) -> this module's
CAMPAIGN_VARIANTS = {"new default": "new default", "new default n=0": "new default, n = 0",
                     "heavy_weather preset": "heavy_weather preset",
                     "polyline default (before)": "polyline default (before)",
                     "ILOS+PID on the planned track": "ILOS+PID on the planned track"}
CAMPAIGNS = {"paper disturbances": "track_paper", "harder (current 1.5, wind 15)": "track_hard"}


def load_campaign(folder: Path) -> dict[str, list[dict[str, Any]]]:
    """The successful runs of a campaign journal (runs.jsonl), per variant, as track metrics.

    Each row: the run's `track.*` metrics without the prefix, its mission index and
    waypoints_total; the last journal line of a run wins (a retried run).
    """
    by_key: dict[str, dict[str, Any]] = {}
    for line in (folder / "runs.jsonl").read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue                      # a line cut off mid-write (the campaign reruns it)
        if r.get("status") == "ok":
            by_key[r["run_key"]] = r
    out: dict[str, list[dict[str, Any]]] = {}
    for r in sorted(by_key.values(), key=lambda x: x["sample"]):
        row = {k[len("track."):]: v for k, v in r.items() if k.startswith("track.")}
        row["mission"] = r.get("axis:mission", r["sample"])
        row["waypoints_total"] = r["waypoints_total"]
        out.setdefault(CAMPAIGN_VARIANTS.get(r["variant"], r["variant"]), []).append(row)
    return out


def campaign_tables(root: Path, out: Path) -> str:
    """The mission-set tables and summary figure from the campaigns under root (track_paper,
    track_hard: `hil campaign configs/campaigns/track_*.yaml --out ROOT/track_*`)."""
    rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    counts = set()
    for cond, name in CAMPAIGNS.items():
        folder = root / name
        if not (folder / "runs.jsonl").exists():
            continue
        for variant, r in load_campaign(folder).items():
            rows[(cond, variant)] = r
            counts.add(len(r))
    out.mkdir(parents=True, exist_ok=True)
    n = "/".join(str(c) for c in sorted(counts))
    return mission_tables(rows, out / "summary.png", f"{n} generated missions (hil.missions, seed {SEED}; "
                          f"campaigns under {root})")


def mission_tables(rows: dict[tuple[str, str], list[dict[str, Any]]], figure: Path, title: str) -> str:
    """Per condition set, per variant: the counts of the pass/fail targets and p50/p95/max."""
    lines = [f"## Mission set: {title}\n",
             "Each cell: p50 / p95 / max over the missions (metrics of hil/track_metrics.py).\n"]
    conds = [c for c in CONDITIONS if any(k[0] == c for k in rows)]
    for cond in conds:
        lines.append(f"### {cond} (configs/scenarios/{CONDITIONS[cond]}.yaml)\n")
        lines.append("| variant | missions | all waypoints in order | rudder at limit <= 2 % | turns not fitted | "
                     + " | ".join(KEYS) + " |")
        lines.append("|" + " --- |" * (len(KEYS) + 5))
        for variant in VARIANTS:
            r = rows.get((cond, variant))
            if not r:
                continue
            in_order = sum(bool(x["passed_in_order"]) for x in r)
            limit_ok = sum((x["rudder_at_limit_fraction"] or 0.0) <= LIMIT_TARGET for x in r)
            unfitted = sum(x["planned_turns_not_fitted"] for x in r)
            cells = []
            for key in KEYS:
                d = distribution([x.get(key) for x in r])   # older journals lack newer keys
                cells.append("-" if d is None else " / ".join(_fmt(y) for y in d))
            lines.append(f"| {variant} | {len(r)} | {in_order} | {limit_ok} | {unfitted} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    plot_summary(rows, figure)
    return "\n".join(lines) + "\n"


def plot_summary(rows: dict[tuple[str, str], list[dict[str, Any]]], path: Path) -> None:
    """Box plots per metric: the variants side by side, one row per condition set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = ("turn_dev_max_m", "straight_xte_rms_m", "polyline_overshoot_max_m",
             "rudder_at_limit_fraction", "mission_time_s")
    conds = [c for c in CONDITIONS if any(k[0] == c for k in rows)]
    fig, ax = plt.subplots(len(conds), len(shown), figsize=(4 * len(shown), 4.5 * len(conds)),
                           squeeze=False)
    names = [v for v in VARIANTS if any((c, v) in rows for c in conds)]
    for i, cond in enumerate(conds):
        for j, key in enumerate(shown):
            data = [[x[key] for x in rows.get((cond, v), []) if x[key] is not None] for v in names]
            a = ax[i, j]
            a.boxplot(data, whis=(5, 95))
            a.set_xticks(range(1, len(names) + 1), [n.replace(" ", "\n", 2) for n in names], fontsize=6)
            a.set_title(f"{key}\n{cond}", fontsize=8)
            if key in ("turn_dev_max_m", "polyline_overshoot_max_m", "straight_xte_rms_m"):
                a.set_yscale("symlog", linthresh=10.0)
            a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# -- RTL from every leg of the paper's mission ----------------------------------------------------
def run_rtl(job: tuple[int, list[str]]) -> dict[str, Any]:
    """Sail the paper mission (lockstep) to the middle of leg `leg`, then RTL to its start.

    RTL as autopilot.modes.goto does it: the path [present position, home] with the present
    heading as the planned track's start; until within 50 m of home or past it.
    """
    leg, extra = job
    sc = load_scenario(_scenario("paper disturbances"), parse_sets(extra))
    cfg = controller_config(deep_merge(sc.controller, {}))
    rng = np.random.default_rng(sc.seed)
    sim = build_simulator(sc, rng)
    ctl = PathController(cfg)
    wps = [Waypoint(n, e) for n, e in sc.waypoints]
    ctl.set_path(wps)
    mission = planned_track(cfg, wps)
    s0 = mission.waypoint_s[leg - 1]
    s1 = min(mission.waypoint_s[leg], s0 + 6000.0)
    switch_s = 0.5 * (s0 + s1)
    home = sc.waypoints[0]
    dt = sc.controller_period_s
    steps = int(round(dt / sc.plant_step_s))
    nav = sense(sim, 0.0, sc.sensors, rng)
    ctl.reset(nav, sim.rudder_angle_rad)
    s = 0.0
    rtl_track = None
    rud, dev, t = [], [], 0.0
    t_rtl = None
    while t < sc.duration_s + 4000.0:
        nav = sense(sim, t, sc.sensors, rng)
        if rtl_track is None:
            s = mission.locate(nav.north_m, nav.east_m, s).s_m
            if s >= switch_s:
                path = [Waypoint(nav.north_m, nav.east_m), Waypoint(home[0], home[1], 50.0)]
                ctl.set_path(path, start_heading_rad=nav.heading_rad)
                ctl.reset(nav, sim.rudder_angle_rad)
                # scored against the go-to track the controller planned (a polyline variant:
                # against the one the planned default plans from here)
                rtl_track = ctl.track or planned_track(cfg, path, nav.heading_rad)
                s, t_rtl = 0.0, t
        out = ctl.update(nav, sim.rudder_angle_rad, dt)
        if rtl_track is not None:
            rud.append(math.degrees(sim.rudder_angle_rad))
            p = rtl_track.locate(nav.north_m, nav.east_m, s)
            s = p.s_m
            dev.append(p.cross_m)
            if out.finished or math.hypot(nav.north_m - home[0], nav.east_m - home[1]) <= 50.0:
                break
        for _ in range(steps):
            sim.step(out.rudder_cmd_rad)
        t = sim.t_s
    r = np.abs(rud)
    arrived = t_rtl is not None and (ctl.finished or math.hypot(nav.north_m - home[0], nav.east_m - home[1]) <= 50.0)
    return {"leg": leg, "arrived": bool(arrived), "rtl_time_s": None if t_rtl is None else t - t_rtl,
            "rudder_at_limit_fraction": float(np.mean(r >= cfg.rudder.angle_max_deg - 0.05)) if r.size else None,
            "rudder_rms_deg": float(np.sqrt(np.mean(r ** 2))) if r.size else None,
            "dev_max_m": float(np.max(np.abs(dev))) if dev else None,
            "warnings": [w.text() for w in (rtl_track.warnings if rtl_track is not None else ())]}


def run_rtl_set(out: Path, jobs: int, only_default: bool = False) -> str:
    """RTL from the middle of each of the paper mission's five legs: new default and polyline.

    Each result is appended to out/rtl.jsonl as it comes back (a stopped run keeps them);
    only_default: the new default only.
    """
    variants = {"new default": [], "polyline default (before)": VARIANTS["polyline default (before)"]}
    if only_default:
        variants = {"new default": []}
    work = [(leg, v) for v in variants.values() for leg in range(1, 6)]
    out.mkdir(parents=True, exist_ok=True)
    res = []
    with ProcessPoolExecutor(jobs) as ex, (out / "rtl.jsonl").open("a") as journal:
        for r in ex.map(run_rtl, work):
            res.append(r)
            journal.write(json.dumps(r) + "\n")
            journal.flush()
    (out / "rtl.json").write_text(json.dumps(res, indent=1))
    lines = ["## RTL from the middle of every leg of the paper's mission (paper disturbances)\n",
             "| variant | leg | home reached | RTL time [s] | rudder at limit | rudder rms [deg] "
             "| max deviation from the go-to track [m] |", "|" + " --- |" * 7]
    for i, name in enumerate(variants):
        for r in res[5 * i: 5 * i + 5]:
            lines.append(f"| {name} | {r['leg']} | {'yes' if r['arrived'] else 'no'} | "
                         f"{_fmt(r['rtl_time_s'] or 0.0)} | {_fmt(r['rudder_at_limit_fraction'] or 0.0)} | "
                         f"{_fmt(r['rudder_rms_deg'] or 0.0)} | "
                         f"{'-' if r['dev_max_m'] is None else _fmt(r['dev_max_m'])} |")
    return "\n".join(lines) + "\n"


# -- the rudder a straight course needs, per heading ------------------------------------------------
def _straight(job: tuple[str, float]) -> tuple[str, float, float, float, float]:
    cond, heading_deg = job
    h = math.radians(heading_deg)
    sets = [f"waypoints=[[0.0,0.0],[{20000.0 * math.cos(h)!r},{20000.0 * math.sin(h)!r}]]",
            "initial.north_m=0.0", "initial.east_m=0.0", f"initial.heading_deg={heading_deg!r}",
            "duration_s=1500.0"]
    res = run_lockstep(load_scenario(_scenario(cond), parse_sets(sets)))
    r = res.track["rudder_deg"][res.track["t_s"] > 400.0]
    return cond, heading_deg, float(r.mean()), float(np.percentile(r, 5)), float(np.percentile(r, 95))


def run_heading_sweep(jobs: int) -> str:
    """Mean and 5-95 % rudder holding a straight line, every 30 deg of heading (t > 400 s).

    The steady part is the rudder budget the disturbances leave for the turns
    (docs/controller.md, "Planned track").
    """
    work = [(c, float(h)) for c in CONDITIONS for h in range(0, 360, 30)]
    with ProcessPoolExecutor(jobs) as ex:
        res = list(ex.map(_straight, work))
    lines = ["## Rudder on a straight line, new default, by heading (t > 400 s of 1500 s)\n",
             "| heading [deg] | " + " | ".join(f"{c}: mean (5-95 %) [deg]" for c in CONDITIONS) + " |",
             "|" + " --- |" * (len(CONDITIONS) + 1)]
    by = {(c, h): (m, lo, hi) for c, h, m, lo, hi in res}
    for h in range(0, 360, 30):
        cells = [f"{by[(c, float(h))][0]:.1f} ({by[(c, float(h))][1]:.1f} .. {by[(c, float(h))][2]:.1f})"
                 for c in CONDITIONS]
        lines.append(f"| {h} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
