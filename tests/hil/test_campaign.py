"""Campaigns: planning (axes, sampling, variants, keys), the engines, error rows, resume."""
import csv
import json
import shlex
from pathlib import Path

import pytest

from autopilot.configio import ConfigError, parse_sets
from hil.campaign import format_value, plan_campaign
from hil.campaign_results import read_journal
from hil.campaign_runner import run_campaign
from hil.cli import build_parser
from hil.cli import main as hil_main
from hil.missions import MissionSetParams, generate_missions, mission_overrides

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs/campaigns/smoke.yaml"
MONTECARLO = ROOT / "configs/campaigns/montecarlo_paper.yaml"
PRED = ROOT / "configs/scenarios/paper_prediction.yaml"
SHORT = ["duration_s=300"]          # keeps every run of the tests under half a second
TIMING = ("run_wall_s", "run_cpu_s", "worker", "wall_time_s", "real_time_factor")


def write_campaign(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(f"scenario: {PRED}\n" + text)
    return p


def read_rows(out: Path) -> list[dict[str, str]]:
    with (out / "runs.csv").open() as fh:
        return list(csv.DictReader(fh))


# --- planning -------------------------------------------------------------------------------

def test_smoke_plan_is_missions_times_variants_with_stable_keys():
    plan = plan_campaign(SMOKE)
    assert len(plan.runs) == 12 and plan.variants == ("default", "n0")
    assert plan.axis_keys == ("mission", "environment.wind.speed_mps")
    assert len({r.key for r in plan.runs}) == 12
    assert [r.key for r in plan_campaign(SMOKE).runs] == [r.key for r in plan.runs]
    missions = generate_missions(MissionSetParams(count=6, seed=7, legs_min=2, legs_max=3,
                                                  leg_min_m=1500.0, leg_max_m=2500.0))
    for r in plan.runs:
        m = dict(r.axes)["mission"]
        n = len(mission_overrides(missions[m]))
        assert list(r.task.sets[:n]) == mission_overrides(missions[m])
        wind = dict(r.axes)["environment.wind.speed_mps"]
        assert 5.0 <= wind <= 15.0
        assert r.task.sets[n] == f"environment.wind.speed_mps={wind!r}"
        if r.variant == "n0":
            assert r.task.sets[-1] == "controller.guidance.prediction_steps=0"
    # both variants of a sample see the same mission and the same wind (paired comparison)
    by_sample = {}
    for r in plan.runs:
        by_sample.setdefault(r.sample, set()).add(r.axes)
    assert all(len(v) == 1 for v in by_sample.values())


def test_command_line_sets_come_after_the_mission_and_before_axes_and_variants():
    plan = plan_campaign(SMOKE, ["duration_s=300"])
    for r in plan.runs:
        i = r.task.sets.index("duration_s=300")
        assert any(s.startswith("duration_s=") for s in r.task.sets[:i])     # the mission's own
        assert r.task.sets[i + 1].startswith("environment.wind.speed_mps=")
    assert {r.key for r in plan.runs}.isdisjoint(r.key for r in plan_campaign(SMOKE).runs)


def test_grid_is_the_product_of_discrete_axes_with_uniform_draws_per_point(tmp_path):
    p = write_campaign(tmp_path, """
axes:
  seed: {range: [1, 3]}
  controller.preset: [default, paper]
  environment.current.speed_mps: {uniform: [0.5, 1.5]}
sampling: {mode: grid, seed: 5}
variants: {a: [], b: {controller.guidance.prediction_steps: 0}}
""")
    plan = plan_campaign(p)
    assert len(plan.runs) == 3 * 2 * 2
    combos = {(dict(r.axes)["seed"], dict(r.axes)["controller.preset"]) for r in plan.runs}
    assert combos == {(s, c) for s in (1, 2, 3) for c in ("default", "paper")}
    currents = [dict(r.axes)["environment.current.speed_mps"] for r in plan.runs]
    assert all(0.5 <= c <= 1.5 for c in currents) and len(set(currents)) == 6
    assert plan.runs[1].task.sets[-1] == "controller.guidance.prediction_steps=0"


def test_random_sampling_draws_lists_cycles_ranges_and_keeps_sample_i(tmp_path):
    text = """
axes:
  seed: {range: [1, 40]}
  controller.preset: [default, paper]
  environment.wind.speed_mps: {uniform: [5, 15]}
sampling: {mode: random, count: COUNT, seed: 11}
"""
    plan = plan_campaign(write_campaign(tmp_path, text.replace("COUNT", "40")))
    assert len(plan.runs) == 40
    assert [dict(r.axes)["seed"] for r in plan.runs] == list(range(1, 41))
    presets = [dict(r.axes)["controller.preset"] for r in plan.runs]
    assert 5 <= presets.count("paper") <= 35
    winds = [dict(r.axes)["environment.wind.speed_mps"] for r in plan.runs]
    assert all(5.0 <= w <= 15.0 for w in winds) and max(winds) - min(winds) > 5.0
    fewer = plan_campaign(write_campaign(tmp_path, text.replace("COUNT", "10")))
    assert [r.key for r in fewer.runs] == [r.key for r in plan.runs[:10]]


@pytest.mark.parametrize("text, match", [
    ("axes: {seed: {range: [3, 1]}}\n", "range"),
    ("axes: {seed: {range: 5}}\n", "range"),
    ("axes: {seed: {uniform: [1, true]}}\n", "uniform"),
    ("axes: {seed: {normal: [0, 1]}}\n", "uniform"),
    ("axes: {seed: []}\n", "empty"),
    ("axes: {mission: [1]}\n", "reserved"),
    ("sampling: {mode: random}\n", "count"),
    ("sampling: {mode: grid, count: 5}\n", "count"),
    ("variants: {a: [], b: []}\n", "identical"),
    ("variants: {a: [nonsense]}\n", "key=value"),
    ("variants: {off: [], b: [seed=2]}\n", "not text"),      # YAML: off is False
    ("axis: {seed: [1]}\n", "unknown key"),
    ("missions: {generated: {count: 0}}\n", "count"),
])
def test_bad_campaign_files_are_config_errors(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        plan_campaign(write_campaign(tmp_path, text))


@pytest.mark.parametrize("value", [1, 2.5, 1e-7, -3e22, 1.5e300, float("inf"), True, "ilos", "a b", "1.5", "x,y", None,
                                   [[0.0, 1.5], [2.0, -3.0]], [1e-7, "a]", "x,y"],
                                   {"enabled": False, "gain": 2e-5, "name": "b c"}])
def test_values_survive_the_set_text(value):
    assert parse_sets([f"k={format_value(value)}"]) == [("k", value)]


def test_rerun_command_parses_back_to_the_runs_overrides():
    plan = plan_campaign(SMOKE, out_dir="out/x")
    for r in plan.runs:
        argv = shlex.split(r.command)
        assert argv[:3] == [".venv/bin/hil", "run", "configs/scenarios/paper_prediction.yaml"]
        args = build_parser().parse_args(argv[1:])
        assert args.lockstep and args.out == f"out/x/rerun/{r.key}"
        assert args.set == list(r.task.sets)


def test_the_montecarlo_campaign_is_1000_paired_runs_over_the_papers_ranges():
    plan = plan_campaign(MONTECARLO)
    assert len(plan.runs) == 1000 and plan.variants == ("default", "ilos")
    axes = [dict(r.axes) for r in plan.runs]
    assert len({a["seed"] for a in axes}) == 500
    for key, lo, hi in [("environment.wind.speed_mps", 5.0, 15.0),
                        ("environment.current.speed_mps", 0.5, 1.5),
                        ("environment.waves.amplitude_m", 0.5, 1.0)]:
        vals = [a[key] for a in axes]
        assert lo <= min(vals) < lo + 0.1 and hi - 0.1 < max(vals) <= hi
    ilos = [r for r in plan.runs if r.variant == "ilos"][0]
    assert ilos.task.sets[-2:] == ("controller.guidance.law=ilos", "controller.heading.law=pid")


# --- running --------------------------------------------------------------------------------

def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_embedded_default_and_an_inprocess_cluster_give_the_same_rows(tmp_path):
    from dask.distributed import Client, LocalCluster

    plan = plan_campaign(SMOKE, SHORT, out_dir="out/x")
    a = run_campaign(plan, tmp_path / "a", workers=2, progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        b = run_campaign(plan, tmp_path / "b", client=client, progress=False)
    assert a.executed == b.executed == 12 and a.failed == b.failed == 0
    rows_a, rows_b = read_rows(tmp_path / "a"), read_rows(tmp_path / "b")
    assert [r["run_key"] for r in rows_a] == [r.key for r in plan.runs]      # plan order
    assert _comparable(rows_a) == _comparable(rows_b)
    assert all(float(r["sim_time_s"]) == pytest.approx(300.0, abs=0.2) for r in rows_a)
    assert len({r["rudder_rms_deg"] for r in rows_a}) == 12                 # real, varied runs
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["runs_total"] == 12 and summary["runs_failed"] == 0
    xte = summary["by_variant"]["n0"]["xte_rms_m"]
    vals = [float(r["xte_rms_m"]) for r in rows_a if r["variant"] == "n0" and r["xte_rms_m"]]
    assert xte["max"] == max(vals) and xte["p50"] <= xte["p95"] <= xte["max"] and xte["n"] == len(vals)
    for name in ("summary.md", "summary.png", "runs.jsonl", "plan.json"):
        assert (tmp_path / "a" / name).stat().st_size > 100

    # the recorded command reruns one run alone, with the same result
    run = plan.runs[3]
    argv = shlex.split(run.command)[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "rerun")
    assert hil_main(argv) == 0
    metrics = json.loads((tmp_path / "rerun" / "metrics.json").read_text())
    assert repr(metrics["max_overshoot_m"]) == rows_a[3]["max_overshoot_m"]
    assert repr(metrics["rudder_rms_deg"]) == rows_a[3]["rudder_rms_deg"]


def test_a_failing_run_becomes_an_error_row_and_the_campaign_goes_on(tmp_path):
    p = write_campaign(tmp_path, """
sets: [duration_s=200]
axes: {seed: [1, 2]}
variants:
  default: []
  broken: [controller.heading.law=nonsense]
""")
    out = run_campaign(plan_campaign(p), tmp_path / "out", scheduler="inline", progress=False)
    rows = read_rows(tmp_path / "out")
    assert len(rows) == 4 and out.failed == 2
    for r in rows:
        if r["variant"] == "broken":
            assert r["status"] == "error" and "ConfigError" in r["error"] and "nonsense" in r["error"]
            assert r["max_overshoot_m"] == ""
        else:
            assert r["status"] == "ok" and r["error"] == "" and float(r["sim_time_s"]) > 199.0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["runs_failed"] == 2 and summary["runs_failed_by_variant"] == {"default": 0, "broken": 2}
    assert summary["by_variant"]["broken"] == {} and "rudder_rms_deg" in summary["by_variant"]["default"]
    assert len(summary["failures"]) == 2 and "nonsense" in summary["failures"][0]["error"]


def test_resume_skips_done_runs_and_retries_failed_ones(tmp_path):
    text = """
sets: [duration_s=200]
axes: {seed: SEEDS}
variants: {default: [], broken: [controller.heading.law=nonsense]}
"""
    p = write_campaign(tmp_path, text.replace("SEEDS", "[1, 2]"))
    out = tmp_path / "out"
    first = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False)
    assert (first.executed, first.skipped, first.failed) == (4, 0, 2)
    journal = out / "runs.jsonl"
    assert len(journal.read_text().splitlines()) == 4
    again = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False,
                         retry_failed=False)
    assert (again.executed, again.skipped) == (0, 4)
    assert len(journal.read_text().splitlines()) == 4
    retry = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False)
    assert (retry.executed, retry.skipped, retry.failed) == (2, 2, 2)   # only the failed ones
    # a larger campaign into the same folder runs only its new runs
    p = write_campaign(tmp_path, text.replace("SEEDS", "[1, 2, 3]"))
    grown = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False,
                         retry_failed=False)
    assert (grown.executed, grown.skipped) == (2, 4)
    assert len(read_rows(out)) == 6
    # reordered seeds and a renamed variant: the same runs (same keys), rows follow the new plan
    p = write_campaign(tmp_path, text.replace("SEEDS", "[3, 2, 1]").replace("broken:", "bad:"))
    moved = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False,
                         retry_failed=False)
    assert (moved.executed, moved.skipped) == (0, 6)
    rows = read_rows(out)
    assert [(r["sample"], r["variant"], r["axis:seed"]) for r in rows] == [
        ("0", "default", "3"), ("0", "bad", "3"), ("1", "default", "2"), ("1", "bad", "2"),
        ("2", "default", "1"), ("2", "bad", "1")]
    assert all(f"seed={r['axis:seed']}" in r["command"] for r in rows)
    # a line cut off by a crash is skipped, and its run runs again
    lines = journal.read_text().splitlines()
    keep = [ln for ln in lines if json.loads(ln)["status"] == "ok"]
    journal.write_text("\n".join(keep[:-1] + [keep[-1][:40]]) + "\n")
    rows, bad = read_journal(journal)
    assert bad == 1 and len(rows) == 2
    healed = run_campaign(plan_campaign(p), out, scheduler="inline", progress=False)
    assert healed.executed == 4 and healed.skipped == 2 and healed.failed == 3


def test_campaign_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["campaign", str(SMOKE), "--out", str(out), "--scheduler", "inline", "--no-progress",
            "--set", "duration_s=150"]
    assert hil_main(argv) == 0
    text = capsys.readouterr().out
    assert "| default | 6 | 0 |" in text and "| n0 | 6 | 0 |" in text
    assert "12 runs now, 0 already done, 0 failed" in text
    assert hil_main(argv) == 0
    assert "0 runs now, 12 already done" in capsys.readouterr().out
    assert hil_main(["campaign", str(SMOKE), "--out", str(out), "--dry-run"]) == 0
    assert "12 runs (2 variants), 0 with a scenario error" in capsys.readouterr().out


def _free_port() -> int:
    import socket

    from hil.sitl.setup import free_port
    return free_port(kind=socket.SOCK_STREAM)


def test_a_campaign_runs_on_a_dask_cluster_started_as_docs_campaigns_md_shows(tmp_path):
    """`dask scheduler` + `dask worker` processes on loopback, then `--scheduler tcp://...`."""
    import subprocess
    import sys
    import time

    dask_cli = Path(sys.executable).parent / "dask"
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = (tmp_path / "scheduler.log").open("w"), (tmp_path / "worker.log").open("w")
    procs = [subprocess.Popen([str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=logs[0], stderr=subprocess.STDOUT)]
    try:
        procs.append(subprocess.Popen([str(dask_cli), "worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                                       "--local-directory", str(tmp_path / "dw")],
                                      stdout=logs[1], stderr=subprocess.STDOUT,
                                      cwd=tmp_path))      # not the checkout: paths must not depend on it
        from dask.distributed import Client

        deadline = time.monotonic() + 60.0
        with Client(address, timeout="30s") as client:
            while len(client.scheduler_info()["workers"]) < 2:
                assert time.monotonic() < deadline, "dask workers did not start"
                time.sleep(0.2)
        plan = plan_campaign(SMOKE, SHORT, out_dir="out/x")
        remote = run_campaign(plan, tmp_path / "remote", scheduler=address, progress=False)
        inline = run_campaign(plan, tmp_path / "inline", scheduler="inline", progress=False)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs:
            f.close()
    assert remote.executed == inline.executed == 12 and remote.failed == 0
    rows = read_rows(tmp_path / "remote")
    assert _comparable(rows) == _comparable(read_rows(tmp_path / "inline"))
    assert len({r["worker"] for r in rows}) == 2          # both worker processes took runs


def test_a_part_of_a_campaign_keeps_its_runs_keys_and_refuses_unknown_names():
    from hil.campaign import select_runs

    plan = plan_campaign(SMOKE)
    part = select_runs(plan, missions=[1, 4], variants=["n0"])
    assert part.variants == ("n0",)
    assert sorted(dict(r.axes)["mission"] for r in part.runs) == [1, 4]
    assert {r.variant for r in part.runs} == {"n0"}
    whole = {r.key: r for r in plan.runs}
    assert all(whole[r.key] == r for r in part.runs)       # the same runs, the same keys
    assert len(select_runs(plan, missions=[0]).runs) == 2  # both variants of mission 0
    with pytest.raises(ConfigError, match="no mission"):
        select_runs(plan, missions=[99])
    with pytest.raises(ConfigError, match="no variant"):
        select_runs(plan, variants=["nope"])


def test_campaign_command_line_runs_only_the_missions_asked(tmp_path):
    out = tmp_path / "part"
    rc = hil_main(["campaign", str(SMOKE), "--out", str(out), "--scheduler", "inline",
                   "--no-progress", "--missions", "2", "--variants", "default", "--set", SHORT[0]])
    assert rc == 0
    rows = read_rows(out)
    assert len(rows) == 1 and rows[0]["variant"] == "default"


@pytest.mark.parametrize("path", sorted((ROOT / "configs/campaigns").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_campaign_plans_and_each_variant_builds_its_controller(path):
    """What docs/ tell users to run: every variant's first run loads and configures."""
    from autopilot.control.path_controller import controller_config
    from hil.campaign import resolve_scenario
    from hil.scenario import load_scenario

    plan = plan_campaign(path)
    assert plan.runs
    for variant in plan.variants:
        run = next(r for r in plan.runs if r.variant == variant)
        scenario = load_scenario(resolve_scenario(run.task.scenario), parse_sets(list(run.task.sets)))
        controller_config(scenario.controller, f"{path.name}: {variant}")
