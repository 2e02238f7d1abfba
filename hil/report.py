"""Reports: metrics.json, track.csv and report.png for a run; a combined compare plot."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hil.track import TRACK_COLUMNS, RunResult  # noqa: E402
from hil.track_plots import draw_track_panels, report_figure  # noqa: E402


def write_track_csv(result: RunResult, path: Path) -> None:
    tr = result.track
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACK_COLUMNS)
        for i in range(len(tr["t_s"])):
            w.writerow([f"{tr[c][i]:.6g}" for c in TRACK_COLUMNS])


def write_metrics(metrics: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(metrics, indent=2) + "\n")


def plot_run(result: RunResult, metrics: dict[str, Any], path: Path) -> None:
    """Six panels: path (with the planned track), cross-track error, heading vs psi_d, rudder,
    f vs f_hat, r vs r_hat; below them planned vs sailed at each turn."""
    tr = result.track
    t = tr["t_s"]
    fig, ax, turn_row = report_figure(result)       # + a row of turn zooms (hil/track_plots.py)
    wn = [w[0] for w in result.scenario.waypoints]
    we = [w[1] for w in result.scenario.waypoints]
    a = ax[0, 0]
    a.plot(we, wn, "k--o", lw=1, label="path")
    a.plot(tr["east_m"], tr["north_m"], "b", lw=1.2, label="ship")
    a.set_xlabel("east [m]"), a.set_ylabel("north [m]"), a.set_aspect("equal", "datalim")
    a.legend(), a.set_title(f"{metrics['scenario']} ({metrics['preset']}: {metrics['guidance_law']}"
                           f" n={metrics['prediction_steps']}, {metrics['heading_law']} {metrics['observer']})")
    a = ax[0, 1]
    a.plot(t, tr["y_e_m"], "b", lw=1, label="y_e to the active leg")
    a.set_xlabel("t [s]"), a.set_ylabel("cross-track y_e [m]")
    a.set_title(f"max overshoot {metrics['max_overshoot_m']:.1f} m, xte rms "
                f"{(metrics['xte_rms_m'] or float('nan')):.1f} m")
    a = ax[1, 0]
    a.plot(t, tr["heading_deg"], "b", lw=1, label="heading")
    a.plot(t, tr["psi_d_deg"], "r", lw=0.8, label="psi_d")
    a.set_xlabel("t [s]"), a.set_ylabel("[deg]"), a.legend()
    a = ax[1, 1]
    a.plot(t, tr["rudder_cmd_deg"], "r", lw=0.6, label="command")
    a.plot(t, tr["rudder_deg"], "b", lw=1, label="actual")
    a.set_xlabel("t [s]"), a.set_ylabel("rudder [deg]"), a.legend()
    a = ax[2, 0]
    a.plot(t, tr["f_rad_s2"], "k", lw=1, label="f (true)")
    a.plot(t, tr["f_hat_rad_s2"], "r", lw=0.8, label="f_hat")
    a.set_xlabel("t [s]"), a.set_ylabel("f [rad/s^2]"), a.legend()
    a.set_title(f"TEEF {metrics['teef']:.3g} rad/s^2")
    a = ax[2, 1]
    a.plot(t, tr["r_deg_s"], "k", lw=1, label="r (true)")
    a.plot(t, tr["r_hat_deg_s"], "r", lw=0.8, label="r_hat")
    a.set_xlabel("t [s]"), a.set_ylabel("r [deg/s]"), a.legend()
    a.set_title(f"TEER {metrics['teer']:.3g} deg/s")
    draw_track_panels(fig, turn_row, result, ax[0, 0], ax[0, 1], metrics)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_run(result: RunResult, metrics: dict[str, Any], out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    write_metrics(metrics, out_dir / "metrics.json")
    write_track_csv(result, out_dir / "track.csv")
    plot_run(result, metrics, out_dir / "report.png")


def plot_compare(runs: Sequence[tuple[str, RunResult]], path: Path) -> None:
    """Paths overlaid, and cross-track error, heading and rudder of each variant."""
    fig, ax = plt.subplots(2, 2, figsize=(13, 9))
    sc = runs[0][1].scenario
    ax[0, 0].plot([w[1] for w in sc.waypoints], [w[0] for w in sc.waypoints], "k--o", lw=1, label="path")
    for name, res in runs:
        tr = res.track
        ax[0, 0].plot(tr["east_m"], tr["north_m"], lw=1, label=name)
        ax[0, 1].plot(tr["t_s"], tr["y_e_m"], lw=1, label=name)
        ax[1, 0].plot(tr["t_s"], tr["heading_deg"], lw=1, label=name)
        ax[1, 1].plot(tr["t_s"], tr["rudder_deg"], lw=0.8, label=name)
    ax[0, 0].set_aspect("equal", "datalim"), ax[0, 0].set_xlabel("east [m]"), ax[0, 0].set_ylabel("north [m]")
    ax[0, 1].set_ylabel("y_e [m]"), ax[1, 0].set_ylabel("heading [deg]"), ax[1, 1].set_ylabel("rudder [deg]")
    for a in ax.flat:
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
