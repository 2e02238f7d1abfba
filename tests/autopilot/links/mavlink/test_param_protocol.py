"""The parameter protocol (links/mavlink/param_protocol.py): list bursts, read, set echo."""
from __future__ import annotations

import pytest
from mavlink_bench import Bench, of_type

from autopilot.links.mavlink.param_protocol import text_field


def test_param_list_streams_every_index_once_in_bounded_bursts(bench):
    bench.gcs.param_request_list_send(1, 1)
    bursts = []
    for _ in range(5):
        bursts.append(of_type(bench.service(), "PARAM_VALUE"))
    n = bench.params.count
    assert [len(x) for x in bursts] == [min(20, max(n - 20 * i, 0)) for i in range(5)] and 40 < n <= 100
    values = [m for burst in bursts for m in burst]
    assert [m.param_index for m in values] == list(range(n))
    assert {m.param_count for m in values} == {n}


def test_param_list_is_per_link():
    b = Bench(n_links=2)
    b.pipes[1].gcs.param_request_list_send(1, 1)
    b.vehicle.service()
    assert of_type(b.pipes[0].received(), "PARAM_VALUE") == []
    assert len(of_type(b.pipes[1].received(), "PARAM_VALUE")) == 20


def test_param_set_echo_is_broadcast_with_the_value_in_effect():
    b = Bench(n_links=2)
    b.service()
    b.pipes[1].received()
    b.pipes[0].gcs.param_set_send(1, 1, b"WP_RADIUS", 321.0, 9)
    b.pipes[0].gcs.param_set_send(1, 1, b"WP_RADIUS", -4.0, 9)       # refused by the config
    b.pipes[0].gcs.param_set_send(1, 1, b"GUID_PRED_N", 7.0, 9)      # INT32, C-cast
    b.vehicle.service()
    for pipe in b.pipes:
        pv = of_type(pipe.received(), "PARAM_VALUE")
        assert [(m.param_id, m.param_value, m.param_type) for m in pv] == \
            [("WP_RADIUS", 321.0, 9), ("WP_RADIUS", 321.0, 9), ("GUID_PRED_N", 7.0, 6)]
    assert b.params.config.controller.guidance.acceptance_radius_m == 321.0
    assert b.params.config.controller.guidance.prediction_steps == 7


def test_param_read_by_name_and_index(bench):
    i = bench.params.index_of("WP_RADIUS")
    bench.gcs.param_request_read_send(1, 1, b"WP_RADIUS", -1)
    bench.gcs.param_request_read_send(1, 1, b"", i)
    bench.gcs.param_request_read_send(1, 1, b"NO_SUCH", -1)
    msgs = bench.service()
    assert [(m.param_id, m.param_index) for m in of_type(msgs, "PARAM_VALUE")] == [("WP_RADIUS", i)] * 2
    assert ["Unknown parameter NO_SUCH"] == [t.text for t in of_type(msgs, "STATUSTEXT")]


@pytest.mark.parametrize("raw, text", [(b"WP_RADIUS\x00\x00", "WP_RADIUS"), ("ADRC_KP", "ADRC_KP"),
                                       (b"\xffA", "\ufffdA")])
def test_text_field(raw, text):
    assert text_field(raw) == text
