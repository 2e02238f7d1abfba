"""The mission-set tables of docs/results.md, built from a campaign journal (tools/mission_set.py)."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # tools.mission_set

from tools.mission_set import campaign_tables, distribution, load_campaign  # noqa: E402


def row(key, sample, variant, dev, limit, in_order=True, status="ok"):
    return {"run_key": key, "sample": sample, "variant": variant, "status": status,
            "axis:mission": sample, "waypoints_total": 5,
            "track.turn_dev_max_m": dev, "track.straight_xte_rms_m": 1.0 + sample,
            "track.straight_xte_max_m": 4.0, "track.polyline_overshoot_max_m": 2.0,
            "track.corner_cut_max_m": 100.0, "track.rudder_at_limit_fraction": limit,
            "track.mission_rudder_rms_deg": 10.0, "track.mission_time_s": 3000.0 + sample,
            "track.passed_in_order": in_order, "track.planned_turns_not_fitted": 0}


def test_tables_from_a_journal_count_targets_and_give_percentiles(tmp_path):
    camp = tmp_path / "track_paper"
    camp.mkdir()
    lines = [row("a", 0, "new default", 5.0, 0.0), row("b", 1, "new default", 9.0, 0.05),
             row("c", 2, "new default", 7.0, 0.01, in_order=False),
             row("d", 0, "new default n=0", 30.0, 0.0),
             row("e", 1, "new default n=0", 0.0, 0.0, status="error")]
    text = "\n".join(json.dumps(x) for x in lines)
    text += "\n" + json.dumps(row("a", 0, "new default", 6.0, 0.0))   # a rerun: the last line wins
    (camp / "runs.jsonl").write_text(text + '\n{"run_key": "cut off')  # a line cut mid-write
    runs = load_campaign(camp)
    assert sorted(runs) == ["new default", "new default, n = 0"]
    assert [r["turn_dev_max_m"] for r in runs["new default"]] == [6.0, 9.0, 7.0]
    assert len(runs["new default, n = 0"]) == 1                # the failed run is left out
    md = campaign_tables(tmp_path, tmp_path / "out")
    line = next(ln for ln in md.splitlines() if ln.startswith("| new default |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    # missions, in order, rudder at limit <= 2 %, turns not fitted, then turn_dev p50/p95/max
    assert cells[1:5] == ["3", "2", "2", "0"]
    p50, p95, mx = distribution([6.0, 9.0, 7.0])
    assert cells[5] == f"{p50:.3g} / {p95:.3g} / {mx:.3g}"
    assert (tmp_path / "out" / "summary.png").stat().st_size > 10_000


def test_distribution_skips_missing_values():
    assert distribution([None, None]) is None
    assert distribution([1.0, None, 3.0]) == pytest.approx((2.0, 2.9, 3.0))
