import pytest

from autopilot.configio import ConfigError, parse_sets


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
