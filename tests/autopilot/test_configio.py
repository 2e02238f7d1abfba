import pytest

from autopilot.configio import ConfigError, deep_merge, load_yaml, parse_sets


@pytest.mark.parametrize("items, expected", [
    (["a.b=3"], [("a.b", 3)]),
    ([" x = [1, 2] "], [("x", [1, 2])]),
    (["k=v=w"], [("k", "v=w")]),
    (["flag=true", "n=null"], [("flag", True), ("n", None)]),
    (None, []),
    (["g=1e-5", "h=-2E3", "i=.5", "j=1_000"], [("g", 1e-5), ("h", -2000.0), ("i", 0.5), ("j", 1000)]),
    (["v=1.2.3", "w=e5", "z=.inf"], [("v", "1.2.3"), ("w", "e5"), ("z", float("inf"))]),
])
def test_parse_sets_values_are_yaml(items, expected):
    assert parse_sets(items) == expected


def test_yaml_files_read_exponent_floats_as_numbers(tmp_path):
    # PyYAML's YAML 1.1 reads `1e-5` as a string: a gain written that way failed far from its cause
    p = tmp_path / "c.yaml"
    p.write_text("controller:\n  gain: 1e-5\n  other: 3e2\n  name: 1e\n")
    assert load_yaml(p) == {"controller": {"gain": 1e-5, "other": 300.0, "name": "1e"}}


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
