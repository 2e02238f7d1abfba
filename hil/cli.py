"""`hil` command line: run a scenario, compare variants.

    hil run SCENARIO.yaml --out DIR [--speed X] [--set dotted.key=value ...]   (SITL: two processes)
    hil run SCENARIO.yaml --lockstep --out DIR [--set dotted.key=value ...]    (one process)
    hil run SCENARIO.yaml --links-lockstep --out DIR [...]   (two processes, stepped in lockstep)
        [--param NAME=VALUE ...]   (PARAM_SET by the run's ground station before the mission)
    hil sitl --scenario S [--speed N] [--gcs-port 14550] [--start-now]   (for your ground station)
    hil compare SCENARIO.yaml --variant NAME:key=value[,key=value] ... [--out DIR]
    hil campaign CAMPAIGN.yaml --out DIR [--scheduler tcp://HOST:8786] [--workers N]   (docs/campaigns.md)
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from autopilot.configio import ConfigError, parse_sets

COMPARE_COLUMNS = ("max_overshoot_m", "xte_rms_m", "xte_max_m", "rudder_saturated_fraction",
                   "rudder_rms_deg", "teef", "teer", "waypoints_reached", "wall_time_s")


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def parse_variant(text: str) -> tuple[str, list[tuple[str, Any]]]:
    """NAME:key=value[,key=value] -> (NAME, [(key, value)])."""

    if ":" not in text:
        return text, []
    name, rest = text.split(":", 1)
    return name, parse_sets([p for p in rest.split(",") if p.strip()])


class ProgressBar:
    """tqdm bar of a SITL run: simulated time, waypoint k of N, cross-track error, speed-up."""

    def __init__(self) -> None:
        self._bar: Any = None

    def __call__(self, p: Any) -> None:
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(total=round(p.expected_s), unit="s", desc="simulated", dynamic_ncols=True,
                             bar_format="{desc} {n_fmt}/{total_fmt} s |{bar}| {elapsed} {postfix}")
        self._bar.n = min(round(p.t_s), self._bar.total)
        xte = "-" if p.cross_track_m is None else f"{p.cross_track_m:+.1f} m"
        speed = "-" if p.speedup is None else f"{p.speedup:.0f}x"
        self._bar.set_postfix_str(f"waypoint {p.waypoint}/{p.waypoints}, xte {xte}, {speed}", refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _parse_params(texts: list[str]) -> dict[str, float]:
    """`NAME=VALUE` ground-station parameters (hil run --param)."""
    out: dict[str, float] = {}
    for text in texts:
        name, sep, value = text.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {text!r}: expected NAME=NUMBER, e.g. AUTO_HEAVY=1") from None
    return out


def cmd_run(args: argparse.Namespace) -> int:
    from hil.lockstep import run_lockstep
    from hil.metrics import score
    from hil.report import write_run
    from hil.scenario import load_scenario
    from hil.sitl import DEFAULT_SPEED, SitlError, run_sitl

    scenario = load_scenario(args.scenario, parse_sets(args.set))
    out = Path(args.out)
    if args.lockstep and args.links_lockstep:
        raise ConfigError("--lockstep (one process) and --links-lockstep (two processes) exclude each other")
    params = _parse_params(args.param)
    if args.lockstep:
        if params:
            raise ConfigError("--param is set by the run's ground station over MAVLink: links only "
                              "(--links-lockstep or --speed), not --lockstep")
        result = run_lockstep(scenario)
    else:
        bar = None if args.quiet else ProgressBar()
        try:
            speed = args.speed or (1.0 if args.hil_can else DEFAULT_SPEED)
            result = run_sitl(scenario, out, speed=speed, lockstep=args.links_lockstep, progress=bar,
                              hil_can=args.hil_can, params=params)
        except SitlError as err:
            print(f"hil run: SITL failed: {err}", file=sys.stderr)
            return 1
        finally:
            if bar is not None:
                bar.close()
    metrics = score(result)
    sitl = getattr(result, "sitl", None)
    if sitl:
        metrics["sitl"] = sitl
    write_run(result, metrics, out)
    if args.quiet:
        print((out / "report.png").resolve())
        return 0
    print(json.dumps({k: metrics[k] for k in ("scenario", "preset") + COMPARE_COLUMNS}, indent=2))
    if sitl:
        pace = (f"lockstep ({sitl['speed']:.0f}x achieved)" if sitl.get("mode") == "lockstep" and sitl["speed"]
                else f"at {sitl['speed']:g}x")
        print(f"SITL {pace}: {sitl['wall_total_s']:.0f} s wall, autopilot control "
              f"{sitl['autopilot_control']}, logs and .tlog in {out}")
    print(f"wrote {out / 'metrics.json'}, {out / 'track.csv'}")
    print(f"report: {(out / 'report.png').resolve()}")
    return 0


def cmd_sitl(args: argparse.Namespace) -> int:
    from hil.scenario import load_scenario
    from hil.sitl import SitlError
    from hil.sitl.live import run_until_interrupted, serve_sitl

    scenario = load_scenario(args.scenario, parse_sets(args.set))
    try:
        return run_until_interrupted(lambda stop: serve_sitl(
            scenario, args.out, speed=args.speed, gcs_port=args.gcs_port, start_now=args.start_now, stop=stop))
    except SitlError as err:
        print(f"hil sitl: {err}", file=sys.stderr)
        return 1


def cmd_compare(args: argparse.Namespace) -> int:
    from hil.lockstep import run_lockstep
    from hil.metrics import score
    from hil.report import plot_compare, write_run
    from hil.scenario import load_scenario

    base_sets = parse_sets(args.set)
    runs, table = [], []
    for text in args.variant or ["baseline"]:
        name, sets = parse_variant(text)
        scenario = load_scenario(args.scenario, base_sets + sets)
        result = run_lockstep(scenario)
        metrics = score(result)
        runs.append((name, result))
        table.append((name, metrics))
        if args.out:
            write_run(result, metrics, Path(args.out) / name)
    header = ["variant"] + list(COMPARE_COLUMNS)
    rows = [[name] + [_fmt(m[c]) for c in COMPARE_COLUMNS] for name, m in table]
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    for r in [header] + rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        plot_compare(runs, out / "compare.png")
        (out / "compare.json").write_text(json.dumps({n: m for n, m in table}, indent=2) + "\n")
        print(f"wrote {out / 'compare.png'} and {out / 'compare.json'}")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    from hil.campaign import plan_campaign, resolve_scenario
    from hil.campaign_runner import run_campaign

    plan = plan_campaign(args.campaign, args.set, args.out)
    if args.missions is not None or args.variants is not None:
        from hil.campaign import select_runs

        missions = None
        if args.missions is not None:
            try:
                missions = [int(x) for x in args.missions.split(",") if x.strip()]
            except ValueError:
                raise ConfigError(f"--missions {args.missions!r}: expected indices like 0,3,15")
        variants = None if args.variants is None else [v.strip() for v in args.variants.split(",")]
        plan = select_runs(plan, missions, variants)
    if args.dry_run:
        from hil.scenario import load_scenario

        bad = 0
        for run in plan.runs:
            try:
                load_scenario(resolve_scenario(run.task.scenario), parse_sets(list(run.task.sets)))
            except ConfigError as err:
                bad += 1
                print(f"{run.key} {run.variant}: {err}", file=sys.stderr)
            print(f"{run.key} sample {run.sample} {run.variant}: {run.command}")
        print(f"{len(plan.runs)} runs ({len(plan.variants)} variants), {bad} with a scenario error")
        return 1 if bad else 0
    outcome = run_campaign(plan, args.out, scheduler=args.scheduler, workers=args.workers,
                           progress=not args.no_progress, retry_failed=not args.no_retry_failed)
    out = Path(args.out)
    print((out / "summary.md").read_text(), end="")
    print(f"{outcome.executed} runs now, {outcome.skipped} already done, {outcome.failed} failed; "
          f"{outcome.wall_time_s:.1f} s wall ({outcome.summary['engine']})")
    print(f"wrote {out / 'runs.csv'}, {out / 'summary.json'}, {out / 'summary.md'}, "
          f"{out / 'summary.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run one scenario and write metrics, track and report")
    r.add_argument("scenario")
    r.add_argument("--lockstep", action="store_true",
                   help="vessel and controller in one process (default: SITL, two processes over "
                        "MAVLink and DroneCAN)")
    r.add_argument("--links-lockstep", action="store_true",
                   help="two processes over the real links, the simulator stepping only when the "
                        "autopilot's command for each sample has arrived (docs/sitl.md)")
    r.add_argument("--speed", type=float, default=None,
                   help="SITL: simulated seconds per wall second (default: hil.sitl.DEFAULT_SPEED)")
    r.add_argument("--out", required=True)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter the run's ground station sets before the mission "
                        "(links only; e.g. AUTO_HEAVY=1)")
    r.add_argument("--hil-can", default=None, metavar="CHANNEL",
                   help="hardware in the loop: a real DroneCAN servo on this SocketCAN channel (can0) "
                        "steers the simulated ship, in real time (docs/hil.md)")
    r.add_argument("--quiet", action="store_true",
                   help="no progress bar and no summary: print only the report's path (scripts)")
    r.set_defaults(func=cmd_run)
    live = sub.add_parser("sitl", help="simulator + autopilot kept running for your ground station "
                                       "(QGroundControl, MAVProxy, MAVSDK) until Ctrl-C; nothing uploaded or armed")
    live.add_argument("--scenario", required=True, help="scenario YAML (vessel, environment, initial state, origin)")
    live.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    live.add_argument("--gcs-port", type=int, default=14550,
                      help="UDP port the vehicle sends MAVLink to (default 14550, as ArduPilot SITL)")
    live.add_argument("--start-now", action="store_true",
                      help="let time run at once (default: the ship waits at its initial state until "
                           "armed in AUTO or GUIDED)")
    live.add_argument("--out", default="out/sitl-live", help="config, logs, .tlog, truth (default out/sitl-live)")
    live.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="scenario override, e.g. origin.lat_deg=59.9")
    live.set_defaults(func=cmd_sitl)
    c = sub.add_parser("compare", help="run variants of a scenario side by side")
    c.add_argument("scenario")
    c.add_argument("--variant", action="append", metavar="NAME:key=value[,key=value]")
    c.add_argument("--lockstep", action="store_true", help="(the only mode so far)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--out")
    c.set_defaults(func=cmd_compare)
    k = sub.add_parser("campaign", help="many lockstep runs in parallel: axes x variants "
                                        "(docs/campaigns.md)")
    k.add_argument("campaign", help="campaign YAML (configs/campaigns/)")
    k.add_argument("--out", required=True, help="campaign folder; rerunning into it resumes")
    k.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (tcp://HOST:8786), or 'inline' (this process, "
                        "one run after another); default: an embedded LocalCluster")
    k.add_argument("--workers", type=int, default=None,
                   help="embedded cluster: worker processes (default: one per core)")
    k.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override for every run (after mission overrides, before axes and "
                        "variants)")
    k.add_argument("--missions", default=None, metavar="I,J,...",
                   help="only these missions of the campaign's mission set (indices), e.g. for a scan")
    k.add_argument("--variants", default=None, metavar="NAME,NAME",
                   help="only these variants (names as in the campaign file)")
    k.add_argument("--dry-run", action="store_true",
                   help="list the runs and their rerun commands, check each scenario loads")
    k.add_argument("--no-progress", action="store_true", help="no progress bar")
    k.add_argument("--no-retry-failed", action="store_true",
                   help="on resume, keep failed runs as they are instead of running them again")
    k.set_defaults(func=cmd_campaign)
    return ap


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
