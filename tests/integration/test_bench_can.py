"""The CAN latency benchmark runs end to end (two processes each) and measures every sample.

Functional only: the numbers are the benchmark's to print (tools/bench.py), not a test's.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tools.bench_can import bare_roundtrip, bench_can_latency  # noqa: E402


def test_bare_roundtrip_answers_every_frame():
    r = bare_roundtrip(samples=30, warmup=3)
    assert r["can_bare_roundtrip_missed"] == 0
    assert 0.0 < r["can_bare_roundtrip_p50_ms"] <= r["can_bare_roundtrip_p99_ms"] < 20.0


def test_command_to_status_measures_every_command():
    r = bench_can_latency(samples=30, warmup=5)
    assert r["can_latency_missed"] == 0 and r["can_latency_samples"] == 30
    assert 0.0 < r["can_latency_p50_ms"] <= r["can_latency_p99_ms"] <= r["can_latency_max_ms"] < 100.0
