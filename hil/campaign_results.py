"""Campaign results: the run journal, the table, summary.json, the summary table and figure.

Files in the campaign folder (docs/campaigns.md):
- `runs.jsonl`: the journal, one JSON object per finished run, appended and flushed as each
  run comes back; resuming reads it (the last line of a key wins), so a campaign stopped at
  any moment loses at most the runs in flight.
- `runs.csv`: one row per planned run that has finished (ok or failed), in plan order: the
  run's key, sample, variant, status, error, wall and CPU time, worker, axis values (`axis:KEY`),
  every metric of metrics.json flattened (`overshoot_per_turn.0.overshoot_m`), then the
  overrides (a JSON list) and the rerun command.
- `summary.json`: runs_total, runs_done, runs_failed, by_variant: {variant: {metric:
  {p50, p95, max, n}}} over the variant's successful runs; the first failures.
- `summary.md` (table) and `summary.png` (the distributions per variant).
"""
from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign import CampaignPlan, PlannedRun

log = logging.getLogger(__name__)

JOURNAL = "runs.jsonl"
TABLE = "runs.csv"
LEAD_COLUMNS = ("run_key", "sample", "variant", "status", "error", "run_wall_s", "run_cpu_s",
                "worker")
TAIL_COLUMNS = ("overrides", "command")
RESERVED = frozenset(LEAD_COLUMNS + TAIL_COLUMNS)
NOT_SUMMARISED = ("seed",)            # identifiers, not outcomes
MAX_FAILURES_LISTED = 20


def _scalar(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return v


def flatten_metrics(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """metrics.json as flat columns: nested keys joined with '.', list items by index."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, name + "."))
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                if isinstance(item, dict):
                    out.update(flatten_metrics(item, f"{name}.{i}."))
                else:
                    out[f"{name}.{i}"] = _scalar(item)
        else:
            out[name] = _scalar(value)
    return out


def read_journal(path: Path) -> tuple[dict[str, dict[str, Any]], int]:
    """Rows of a journal by run key (the last line of a key wins).

    Returns:
        (rows by key, number of unreadable lines: a run cut off by a crash mid-write).
    """
    rows: dict[str, dict[str, Any]] = {}
    bad = 0
    if not path.exists():
        return rows, bad
    with path.open() as fh:
        for line in fh:
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                rows[row["run_key"]] = row
            except (json.JSONDecodeError, KeyError, TypeError):
                bad += 1
    if bad:
        log.warning("%s: %d unreadable line(s) skipped; those runs will run again", path, bad)
    return rows, bad


def full_row(run: PlannedRun, result: dict[str, Any]) -> dict[str, Any]:
    """A worker's result (key, status, error, wall time, worker, metrics) with the plan's data."""
    row: dict[str, Any] = {"run_key": run.key, "sample": run.sample, "variant": run.variant}
    row.update({c: result.get(c) for c in LEAD_COLUMNS[3:]})
    row.update({f"axis:{k}": v for k, v in run.axes})
    row.update({k: v for k, v in result.items() if k not in RESERVED})
    row["overrides"] = list(run.task.sets)
    row["command"] = run.command
    return row


def _metric_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Metric columns in first-seen order, list items of one metric kept together by index."""
    rank: dict[str, int] = {}
    keys: list[str] = []
    for row in rows:
        for k in row:
            if k in RESERVED or k.startswith("axis:") or k in keys:
                continue
            keys.append(k)
            parts = k.split(".")
            for part in (parts[0], parts[-1]):
                rank.setdefault(part, len(rank))

    def order(k: str) -> tuple[int, int, int]:
        parts = k.split(".")
        idx = next((int(p) for p in parts[1:] if p.isdigit()), -1)
        return rank[parts[0]], idx, rank[parts[-1]]

    return sorted(keys, key=order)


def table_rows(plan: CampaignPlan, rows_by_key: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The finished rows of this plan in plan order (other plans' rows in the journal left out).

    A row found by its key takes sample, variant, axes and command from this plan: a resumed
    campaign may have renamed a variant or reordered an axis (same overrides, same key).
    """
    out = []
    for r in plan.runs:
        row = rows_by_key.get(r.key)
        if row is not None:
            out.append(full_row(r, {k: v for k, v in row.items() if not k.startswith("axis:")}))
    return out


def write_table(plan: CampaignPlan, rows: list[dict[str, Any]], path: Path) -> list[str]:
    """Write runs.csv (see module doc). Returns the column names."""
    columns = (list(LEAD_COLUMNS) + [f"axis:{k}" for k in plan.axis_keys] + _metric_columns(rows)
               + list(TAIL_COLUMNS))

    def cell(row: dict[str, Any], c: str) -> Any:
        v = row.get(c)
        if v is None:
            return ""
        if c == "overrides":
            return json.dumps(v)
        return repr(v) if isinstance(v, float) else v

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for row in rows:
            w.writerow([cell(row, c) for c in columns])
    return columns


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def distribution(values: list[float]) -> dict[str, float | int]:
    """p50, p95 (linear interpolation), max and count of a list of numbers."""
    a = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max()), "n": int(a.size)}


def summarise(plan: CampaignPlan, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """summary.json's content (see module doc)."""
    metrics = [c for c in _metric_columns(rows)
               if c not in NOT_SUMMARISED and not c.endswith(".waypoint")]
    by_variant: dict[str, dict[str, Any]] = {}
    failed_by_variant: dict[str, int] = {}
    ok_by_variant: dict[str, int] = {}
    for variant in plan.variants:
        ok = [r for r in rows if r["variant"] == variant and r["status"] == "ok"]
        ok_by_variant[variant] = len(ok)
        failed_by_variant[variant] = sum(1 for r in rows if r["variant"] == variant
                                         and r["status"] != "ok")
        stats = {}
        for m in metrics:
            vals = [r[m] for r in ok if _is_number(r.get(m))]
            if vals:
                stats[m] = distribution(vals)
        by_variant[variant] = stats
    failures = [{"run_key": r["run_key"], "variant": r["variant"], "error": r["error"],
                 "command": r["command"]} for r in rows if r["status"] != "ok"]
    return {
        "campaign": plan.name,
        "source": plan.source,
        "scenario": plan.scenario,
        "runs_total": len(plan.runs),
        "runs_done": len(rows),
        "runs_failed": len(failures),
        "runs_ok_by_variant": ok_by_variant,
        "runs_failed_by_variant": failed_by_variant,
        "by_variant": by_variant,
        "report_metrics": list(plan.report_metrics),
        "failures": failures[:MAX_FAILURES_LISTED],
    }


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary table: one row per variant, `p50 / p95 / max` per report metric."""
    metrics = summary["report_metrics"]
    lines = [f"Campaign `{summary['campaign']}` ({summary['scenario']}): "
             f"{summary['runs_done']} of {summary['runs_total']} runs done, "
             f"{summary['runs_failed']} failed. Cells: p50 / p95 / max over the successful runs.",
             "",
             "| variant | runs ok | failed | " + " | ".join(metrics) + " |",
             "| --- | --- | --- | " + " | ".join("---" for _ in metrics) + " |"]
    for variant, stats in summary["by_variant"].items():
        cells = []
        for m in metrics:
            s = stats.get(m)
            cells.append("-" if s is None
                         else f"{_fmt(s['p50'])} / {_fmt(s['p95'])} / {_fmt(s['max'])}")
        lines.append(f"| {variant} | {summary['runs_ok_by_variant'][variant]} | "
                     f"{summary['runs_failed_by_variant'][variant]} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_summary(plan: CampaignPlan, rows: list[dict[str, Any]], path: Path) -> None:
    """Box plots of each report metric per variant: box p25-p75, line p50, whiskers p5-p95."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = list(plan.report_metrics)
    ncol = min(3, max(1, len(metrics)))
    nrow = math.ceil(len(metrics) / ncol) if metrics else 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.6 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, metrics):
        data, labels = [], []
        for variant in plan.variants:
            vals = [r[m] for r in rows if r["variant"] == variant and r["status"] == "ok"
                    and _is_number(r.get(m))]
            data.append(vals if vals else [math.nan])
            labels.append(f"{variant}\n(n={len(vals)})")
        ax.boxplot(data, whis=(5, 95), flierprops={"markersize": 3})
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_title(m, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"{plan.name}: distributions per variant (whiskers p5-p95, dots beyond)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_results(plan: CampaignPlan, rows_by_key: dict[str, dict[str, Any]], out: Path,
                  extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write runs.csv, summary.json, summary.md and summary.png. Returns the summary."""
    rows = table_rows(plan, rows_by_key)
    write_table(plan, rows, out / TABLE)
    summary = summarise(plan, rows)
    summary.update(extra or {})
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(summary_markdown(summary))
    plot_summary(plan, rows, out / "summary.png")
    return summary
