"""`sim-bridge` command line: standard manoeuvres and Nomoto identification.

    sim-bridge maneuver turning --vessel FILE --rudder-deg 35 [--side starboard|port] [--json] [--plot F.png]
    sim-bridge maneuver zigzag  --vessel FILE --angle-deg 10  [--side ...] [--json] [--plot F.png]
    sim-bridge identify --vessel FILE [--json]
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from typing import Callable

from autopilot.configio import ConfigError
from sim_bridge.identify import identify_nomoto
from sim_bridge.maneuvers import Record, turning_circle, zigzag
from sim_bridge.vessel import load_vessel

log = logging.getLogger(__name__)


def _print_table(title: str, values: dict[str, object]) -> None:
    print(title)
    for key, val in values.items():
        text = f"{val:.4g}" if isinstance(val, float) else str(val)
        print(f"  {key:<28} {text}")


def _plot(path: str, rec: Record, length_m: float, title: str, with_heading: bool) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 2 if with_heading else 1
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 5))
    ax = axes[0] if with_heading else axes
    ax.plot([e / length_m for e in rec.east_m], [x / length_m for x in rec.north_m])
    ax.set_xlabel("east / L")
    ax.set_ylabel("north / L")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.grid(True)
    if with_heading:
        ax2 = axes[1]
        ax2.plot(rec.t_s, [math.degrees(p) for p in rec.psi_rad], label="heading [deg]")
        ax2.plot(rec.t_s, [math.degrees(d) for d in rec.rudder_rad], label="rudder [deg]")
        ax2.set_xlabel("t [s]")
        ax2.legend()
        ax2.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _emit(args: argparse.Namespace, title: str, out: dict) -> None:
    """One JSON object with --json, else a short table under title."""
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(title, out)


def _cmd_turning(args: argparse.Namespace) -> int:
    params = load_vessel(args.vessel)
    res = turning_circle(params, args.rudder_deg, args.side, dt_s=args.dt_s)
    out = {"vessel": params.name, **res.summary()}
    _emit(args, f"turning circle, {params.name}, {args.rudder_deg} deg {args.side}", out)
    if args.plot:
        _plot(args.plot, res.record, params.principal.length_m,
              f"{params.name} {args.rudder_deg} deg turn ({args.side})", False)
    return 0


def _cmd_zigzag(args: argparse.Namespace) -> int:
    params = load_vessel(args.vessel)
    res = zigzag(params, args.angle_deg, args.side, dt_s=args.dt_s, executions=args.executions)
    out = {"vessel": params.name, **res.summary()}
    _emit(args, f"zigzag {args.angle_deg}/{args.angle_deg}, {params.name}, {args.side} first", out)
    if args.plot:
        _plot(args.plot, res.record, params.principal.length_m,
              f"{params.name} {args.angle_deg}/{args.angle_deg} zigzag", True)
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    params = load_vessel(args.vessel)
    fit = identify_nomoto(params, args.angle_deg, dt_s=args.dt_s, window_s=args.window_s)
    out = {"vessel": params.name, **fit.summary()}
    _emit(args, f"Nomoto K-T from a {args.angle_deg}/{args.angle_deg} zigzag, {params.name}", out)
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vessel", required=True, help="vessel YAML file (configs/vessels/*.yaml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--dt-s", type=float, default=None, help="integration step [s] (default dt U/L = 0.0034)")


def register_maneuver(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("maneuver", help="standard manoeuvres in calm water")
    msub = p.add_subparsers(dest="maneuver", required=True)
    t = msub.add_parser("turning", help="turning circle")
    _common(t)
    t.add_argument("--rudder-deg", type=float, default=35.0)
    t.add_argument("--side", choices=("starboard", "port"), default="starboard")
    t.add_argument("--plot", help="write a trajectory plot (PNG)")
    t.set_defaults(func=_cmd_turning)
    z = msub.add_parser("zigzag", help="angle/angle zigzag")
    _common(z)
    z.add_argument("--angle-deg", type=float, default=10.0)
    z.add_argument("--side", choices=("starboard", "port"), default="starboard",
                   help="first rudder to this side")
    z.add_argument("--executions", type=int, default=4, help="rudder reversals to simulate")
    z.add_argument("--plot", help="write trajectory and heading/rudder plots (PNG)")
    z.set_defaults(func=_cmd_zigzag)


def register_identify(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="Nomoto K, T from a simulated zigzag (docs/vessels.md)")
    _common(p)
    p.add_argument("--angle-deg", type=float, default=10.0)
    p.add_argument("--window-s", type=float, default=None, help="fit window [s] (default: whole record)")
    p.set_defaults(func=_cmd_identify)


# Subcommands: to add one (e.g. `servo`), write a register_<name>(sub) function that adds
# its parser and sets `func`, then append (name, register_<name>) here.
SUBCOMMANDS: list[tuple[str, Callable[[argparse._SubParsersAction], None]]] = [
    ("maneuver", register_maneuver),
    ("identify", register_identify),
    ("servo", __import__("sim_bridge.servo_cli", fromlist=["register_servo"]).register_servo),
    ("sitl", __import__("sim_bridge.sitl", fromlist=["register_sitl"]).register_sitl),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-bridge", description="MMG vessel simulator tools")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    for _name, register in SUBCOMMANDS:
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"sim-bridge: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
