"""The rudder-at-its-stop advisory of AUTO, measured on the mission set (docs/controller.md,
"Rudder reserve"; docs/results.md, "Mission set").

    python tools/stop_advisory.py [--missions 50] [--seed 1] [--workers 2]   (JSON, ~4 min here)
                                  [--rule S:F ...]   (other rules than AUTO's 60:0.02)

For each generated mission of hil.missions (seed 1) in both condition sets, the default
preset in lockstep; its applied rudder is run through the advisory's rule (the constants of
autopilot.modes.auto: at the limit within STOP_MARGIN_DEG for more than STOP_ADVISE_S and
more than STOP_ADVISE_FRACTION of the time so far) to find whether and when the warning
would be said. Each mission it is said on is sailed again with the advice taken at once:
the two parameters of `heavy_weather` applied through PathController.reconfigure (what a
PARAM_SET does) at the moment the rule fires. The rudder at its limit is the fraction of the
time up to the last waypoint (the run-out after it left out), the same in both runs.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autopilot.configio import deep_merge, parse_sets  # noqa: E402
from autopilot.control.path_controller import ControllerConfig, PathController, controller_config  # noqa: E402
from autopilot.control.presets import HEAVY_WEATHER_CHANGES  # noqa: E402  (GUID_PRED_N, GUID_TRN_RSVF)
from autopilot.modes.auto import STOP_ADVISE_FRACTION, STOP_ADVISE_S, STOP_MARGIN_DEG, StopWatch  # noqa: E402
from hil.lockstep import run_lockstep  # noqa: E402
from hil.missions import MissionSetParams, generate_missions, mission_overrides  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402

CONDITIONS = {"paper": "paper_prediction", "harder": "track_hard"}
TARGET = 0.02      # the mission set's target for the rudder at its limit (docs/results.md)


def advised_at(t_s: np.ndarray, rudder_deg: np.ndarray, limit_deg: float,
               stop_s: float = STOP_ADVISE_S, fraction: float = STOP_ADVISE_FRACTION) -> float | None:
    """When the advisory's rule (AUTO's StopWatch) first holds on this rudder series (None: never)."""
    watch = StopWatch(stop_s, fraction)
    dts = np.diff(t_s, prepend=t_s[0])
    for t, dt, rudder in zip(t_s.tolist(), dts.tolist(), np.radians(rudder_deg).tolist()):
        if watch.step(dt, rudder, limit_deg):
            return t
    return None


class FollowsAdvice(PathController):
    """The default that takes the advice the moment it is said (the same rule, on the
    applied rudder it is given), through reconfigure as a PARAM_SET would."""

    def __init__(self, cfg: ControllerConfig, base: dict[str, Any],
                 stop_s: float = STOP_ADVISE_S, fraction: float = STOP_ADVISE_FRACTION) -> None:
        super().__init__(cfg)
        self._watch = StopWatch(stop_s, fraction)
        self._heavy = controller_config(deep_merge(base, HEAVY_WEATHER_CHANGES), "advice")
        self.switched_t: float | None = None

    def update(self, nav, rudder_applied_rad, dt):       # noqa: ANN001 (PathController's)
        if self.switched_t is None and self._watch.step(dt, rudder_applied_rad, self.cfg.rudder.angle_max_deg):
            self.switched_t = nav.stamp_s
            self.reconfigure(self._heavy, nav, rudder_applied_rad)
        return super().update(nav, rudder_applied_rad, dt)


def _run(job: tuple[str, int, list[str], bool],
         rules: tuple[tuple[float, float], ...] = ((STOP_ADVISE_S, STOP_ADVISE_FRACTION),)) -> dict[str, Any]:
    """One mission: as the default sails it (follow False: when each rule would fire), or
    taking the advice when rules[0] fires (follow True)."""
    sea, index, sets, follow = job
    scenario = load_scenario(ROOT / "configs" / "scenarios" / f"{CONDITIONS[sea]}.yaml", parse_sets(sets))
    made: list[FollowsAdvice] = []

    def make(cfg: ControllerConfig) -> PathController:
        made.append(FollowsAdvice(cfg, scenario.controller, *rules[0]))
        return made[-1]

    res = run_lockstep(scenario, make_controller=make if follow else PathController)
    t, rudder = res.track["t_s"], res.track["rudder_deg"]
    end = t[-1] - scenario.after_finish_s if res.finished else t[-1]
    keep = t <= end + 1e-9
    limit = res.controller.rudder.angle_max_deg
    return {"sea": sea, "mission": index, "follow": follow, "finished": res.finished,
            "reached": res.waypoints_reached, "end_s": float(end),
            "at_limit_fraction": float(np.mean(np.abs(rudder[keep]) >= limit - STOP_MARGIN_DEG)),
            "advised_t_s": [advised_at(t, rudder, limit, *rule) for rule in rules] if not follow else None,
            "switched_t_s": made[0].switched_t if made else None}


def _summary(first: list[dict[str, Any]], again: list[dict[str, Any]]) -> dict[str, Any]:
    followed = {(r["sea"], r["mission"]): r for r in again}
    out: dict[str, Any] = {}
    for sea in CONDITIONS:
        rows = [r for r in first if r["sea"] == sea]
        said = [r for r in rows if r["advised_t_s"] is not None]
        over = [r for r in rows if r["at_limit_fraction"] > TARGET]
        share = [r["advised_t_s"] / r["end_s"] for r in said]
        pairs = [(r, followed[(sea, r["mission"])]) for r in said]
        taken = [followed.get((sea, r["mission"]), r) for r in rows]
        out[sea] = {
            "missions": len(rows),
            "within_2pct_default": len(rows) - len(over),
            "within_2pct_advice_taken_at_once": sum(r["at_limit_fraction"] <= TARGET for r in taken),
            "said": len(said),
            "said_and_above_2pct": sum(r["at_limit_fraction"] > TARGET for r in said),
            "above_2pct_not_said": [r["mission"] for r in over if r["advised_t_s"] is None],
            "said_at_share_of_mission_p50_min_max": ([round(float(np.percentile(share, 50)), 2),
                                                      round(min(share), 2), round(max(share), 2)]
                                                     if share else None),
            "said_within_2pct_default": sum(a["at_limit_fraction"] <= TARGET for a, _ in pairs),
            "said_within_2pct_advice_taken_at_once": sum(b["at_limit_fraction"] <= TARGET for _, b in pairs),
            "advice_taken_at_once_worse": [[a["mission"], round(100 * a["at_limit_fraction"], 2),
                                            round(100 * b["at_limit_fraction"], 2)]
                                           for a, b in pairs if b["at_limit_fraction"] > a["at_limit_fraction"]],
            "mission_time_s_p50_default_advice": [round(float(np.median([r["end_s"] for r in rows])), 0),
                                                  round(float(np.median([r["end_s"] for r in taken])), 0)],
            "not_finished_advice": [r["mission"] for r in taken if not r["finished"]],
        }
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rule", action="append", default=None, metavar="S:F",
                    help="seconds at the stop and fraction of the time (default AUTO's)")
    args = ap.parse_args(argv)
    rules = tuple((float(r.split(":")[0]), float(r.split(":")[1])) for r in args.rule) \
        if args.rule else ((STOP_ADVISE_S, STOP_ADVISE_FRACTION),)
    missions = generate_missions(MissionSetParams(count=args.missions, seed=args.seed))
    jobs = [(sea, i, mission_overrides(m), False) for sea in CONDITIONS for i, m in enumerate(missions)]
    out: dict[str, Any] = {"seed": args.seed}
    with ProcessPoolExecutor(args.workers) as pool:
        first = list(pool.map(_run, jobs, [rules] * len(jobs)))
        for k, rule in enumerate(rules):
            rows_k = [{**r, "advised_t_s": r["advised_t_s"][k]} for r in first]
            advised = [(r["sea"], r["mission"], mission_overrides(missions[r["mission"]]), True)
                       for r in rows_k if r["advised_t_s"] is not None]
            again = list(pool.map(_run, advised, [(rule,)] * len(advised)))
            out[f"{rule[0]:g}:{rule[1]:g}"] = _summary(rows_k, again)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
