"""Running a campaign plan: one run on a worker, the engines, resume, progress.

Engines (docs/campaigns.md has the reasons):
- default: an embedded Dask `LocalCluster` on this machine, one worker process per core,
  one thread each (lockstep runs are pure Python: threads would share one GIL);
- `scheduler="tcp://HOST:8786"`: an existing Dask distributed cluster (`dask scheduler`,
  `dask worker`); every worker needs this project installed (its own checkout: run
  scenario paths are relative to the checkout);
- `scheduler="inline"`: one run after another in this process (debugging, profiling);
- or a `dask.distributed.Client` passed in (tests use an in-process LocalCluster).

Wall-clock reads here are for reports only (run wall time, the progress bar's ETA).
"""
from __future__ import annotations

import json
import logging
import os
import socket
import time
import traceback
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autopilot.configio import parse_sets
from hil.campaign import CampaignPlan, RunTask, resolve_scenario
from hil.campaign_results import JOURNAL, flatten_metrics, full_row, read_journal, write_results

log = logging.getLogger(__name__)

INLINE = "inline"


def describe_error(err: BaseException) -> str:
    """One line: exception type, message and where it was raised (file:line, function)."""
    tb = traceback.extract_tb(err.__traceback__)
    where = ""
    if tb:
        f = tb[-1]
        where = f" (at {Path(f.filename).name}:{f.lineno} in {f.name})"
    msg = " ".join(str(err).split())
    return f"{type(err).__name__}: {msg}{where}"


def execute_run(task: RunTask) -> dict[str, Any]:
    """Load, run in lockstep and score one run; a failure becomes an error row, never raises.

    Returns:
        {run_key, status: "ok" | "error", error, run_wall_s, run_cpu_s (this process's CPU
        time), worker, **flattened metrics}.
    """
    from hil.lockstep import run_lockstep
    from hil.metrics import score
    from hil.scenario import load_scenario

    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"run_key": task.key, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        scenario = load_scenario(resolve_scenario(task.scenario), parse_sets(list(task.sets)))
        metrics = flatten_metrics(score(run_lockstep(scenario)))
        row.update(status="ok", error=None)
        row.update({k: v for k, v in metrics.items() if k not in row})
    except Exception as err:        # a failing run is a row, the campaign goes on
        row.update(status="error", error=describe_error(err))
    row["run_wall_s"] = time.perf_counter() - t0
    row["run_cpu_s"] = time.process_time() - c0     # well below run_wall_s: cores oversubscribed
    return row


def default_workers() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A Dask client: on an embedded LocalCluster (scheduler None) or an existing scheduler.

    Args:
        scheduler: None for the embedded cluster, else a scheduler address (tcp://HOST:8786).
        workers: embedded cluster size (default: one per core); ignored with a scheduler.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    # Dask logs every start, connection and shutdown at INFO (and a harmless CommClosedError
    # traceback at close); above WARNING they would bury the progress bar.
    dlog = logging.getLogger("distributed")
    level = dlog.level
    dlog.setLevel(max(level, logging.WARNING))
    try:
        if scheduler:
            with Client(scheduler, timeout="30s") as client:
                yield client
        else:
            # No statistical profiler on the workers: it samples the running task's stack
            # every 10 ms, taking the interpreter lock from the run, for a dashboard we do not
            # use (docs/campaigns.md). The nannies pass this config to the worker processes.
            with dask.config.set({"distributed.worker.profile.enabled": False}), \
                    LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                 processes=True, dashboard_address=":0",   # any free port
                                 silence_logs=logging.WARNING) as cluster, \
                    Client(cluster) as client:
                yield client
    finally:
        dlog.setLevel(level)


def iter_dask(client: Any, tasks: list[RunTask]) -> Iterator[tuple[RunTask, dict[str, Any]]]:
    """Submit every task, yield (task, result) as they finish (any order)."""
    from dask.distributed import as_completed

    futures = {client.submit(execute_run, t, key=f"campaign-run-{t.key}", pure=False): t
               for t in tasks}
    pending = set(futures)
    try:
        for fut in as_completed(futures):
            task = futures[fut]
            pending.discard(fut)
            try:
                row = fut.result()
            except Exception as err:        # the worker died or could not unpickle the task
                row = {"run_key": task.key, "status": "error", "run_wall_s": None,
                       "run_cpu_s": None, "worker": None, "error": "worker: " + describe_error(err)}
            fut.release()
            yield task, row
    finally:
        if pending:                         # stopped early (Ctrl-C, an error here)
            client.cancel(list(pending))


def iter_inline(tasks: Iterable[RunTask]) -> Iterator[tuple[RunTask, dict[str, Any]]]:
    for t in tasks:
        yield t, execute_run(t)


@dataclass(frozen=True)
class CampaignOutcome:
    plan: CampaignPlan
    out_dir: Path
    executed: int                 # runs run by this invocation
    skipped: int                  # already done (resume)
    failed: int                   # failed runs in the table (this invocation or before)
    wall_time_s: float            # this invocation, engine start-up included
    summary: dict[str, Any]


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="run", dynamic_ncols=True,
                mininterval=1.0, smoothing=0.05, desc="campaign")


def run_campaign(plan: CampaignPlan, out_dir: str | Path, scheduler: str | None = None,
                 workers: int | None = None, client: Any = None, progress: bool = True,
                 retry_failed: bool = True) -> CampaignOutcome:
    """Run the plan's runs not already done in out_dir, then write the results.

    Args:
        plan: from hil.campaign.plan_campaign. out_dir: the campaign folder (resumed if it
            holds a journal). scheduler: None (embedded LocalCluster), "inline", or a Dask
            scheduler address. workers: embedded cluster size. client: a Dask client to use
            instead. progress: show the progress bar (stderr). retry_failed: run again the
            runs that failed before (a successful run is never run twice).
    Returns:
        What ran, and the summary (also in out_dir/summary.json).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    journal = out / JOURNAL
    rows, _ = read_journal(journal)
    by_key = {r.key: r for r in plan.runs}

    def done(key: str) -> bool:
        row = rows.get(key)
        return row is not None and (row.get("status") == "ok" or not retry_failed)

    todo = [r.task for r in plan.runs if not done(r.key)]
    skipped = len(plan.runs) - len(todo)
    (out / "plan.json").write_text(json.dumps(
        {"campaign": plan.name, "source": plan.source, "scenario": plan.scenario,
         "runs": [{"run_key": r.key, "sample": r.sample, "variant": r.variant,
                   "axes": dict(r.axes), "command": r.command} for r in plan.runs]},
        indent=1) + "\n")
    failed_now = sum(1 for r in plan.runs if done(r.key) and rows[r.key].get("status") != "ok")
    executed = 0
    engine = ("inline" if scheduler == INLINE else "client" if client is not None
              else scheduler or f"embedded LocalCluster ({workers or default_workers()} workers)")
    bar = _progress(len(plan.runs), skipped, progress and bool(todo))
    try:
        with journal.open("a") as fh, _engine(todo, scheduler, workers, client) as results:
            for task, result in results:
                row = full_row(by_key[task.key], result)
                fh.write(json.dumps(row) + "\n")
                fh.flush()                  # a crash loses at most the runs in flight
                rows[task.key] = row
                executed += 1
                failed_now += row["status"] != "ok"
                bar.set_postfix_str(f"failed {failed_now}", refresh=False)
                bar.update(1)
    finally:
        bar.close()
        wall = time.perf_counter() - t0
        summary = write_results(plan, rows, out, {"engine": engine, "executed": executed,
                                                  "skipped": skipped, "wall_time_s": wall})
    return CampaignOutcome(plan, out, executed, skipped, summary["runs_failed"], wall, summary)


@contextmanager
def _engine(todo: list[RunTask], scheduler: str | None, workers: int | None,
            client: Any) -> Iterator[Iterator[tuple[RunTask, dict[str, Any]]]]:
    """The results of `todo` as an iterator; closed (in-flight runs cancelled) on the way out."""
    if not todo:
        yield iter(())
    elif scheduler == INLINE:
        yield iter_inline(todo)
    elif client is not None:
        gen = iter_dask(client, todo)
        try:
            yield gen
        finally:
            gen.close()
    else:
        with dask_client(scheduler, workers) as c:
            gen = iter_dask(c, todo)
            try:
                yield gen
            finally:
                gen.close()
