import pytest

from autopilot.configio import ConfigError, deep_merge, parse_sets


@pytest.mark.parametrize("items, expected", [
    (["a.b=3"], [("a.b", 3)]),
    ([" x = [1, 2] "], [("x", [1, 2])]),
    (["k=v=w"], [("k", "v=w")]),
    (["flag=true", "n=null"], [("flag", True), ("n", None)]),
    (None, []),
])
def test_parse_sets_values_are_yaml(items, expected):
    assert parse_sets(items) == expected


def test_parse_sets_refuses_an_item_without_equals():
    with pytest.raises(ConfigError, match="expected dotted.key=value"):
        parse_sets(["controller.preset"])


def test_deep_merge_merges_mappings_key_by_key_and_copies():
    base = {"guidance": {"law": "backstepping", "gain_per_m": 0.003}, "sample_s": 0.1, "l": [1]}
    over = {"guidance": {"gain_per_m": 0.01}, "sample_s": 0.2, "heading": {"law": "pid"}}
    out = deep_merge(base, over)
    assert out == {"guidance": {"law": "backstepping", "gain_per_m": 0.01}, "sample_s": 0.2,
                   "l": [1], "heading": {"law": "pid"}}
    out["guidance"]["law"] = "ilos"
    out["l"].append(2)
    out["heading"]["law"] = "adrc"
    assert base["guidance"]["law"] == "backstepping" and base["l"] == [1]     # neither argument changed
    assert over["heading"]["law"] == "pid" and "law" not in over["guidance"]
    assert deep_merge(base, {"guidance": 5})["guidance"] == 5                 # a non-mapping replaces
