"""YAML in, validated frozen dataclasses out (a leaf module: no project imports).

Every section of configuration is a frozen dataclass declared next to the code that
uses it, with units in the field names and range checks in `__post_init__`.
`from_mapping` builds such a dataclass (recursively, for nested dataclass fields) from
a plain mapping: an unknown key is an error that names the file and the dotted key,
a missing key takes the dataclass default.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or file is invalid; the message names file and key."""


class _Loader(yaml.SafeLoader):
    """SafeLoader whose floats follow YAML 1.2: `1e-5` and `2E3` are numbers.

    PyYAML implements YAML 1.1, where a float needs a dot (`1.0e-5`), so `--set
    controller.x=1e-5` or `gain: 1e-5` in a file silently became the string "1e-5" and
    failed later as a type error far from its cause. Everything the project reads as YAML
    goes through this loader (load_yaml, parse_set_value, the campaign axes).
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+][0-9]+)?
                    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_load(text: str) -> Any:
    """Parse YAML text with the project's loader (YAML 1.2 floats; safe tags only)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (_Loader is a SafeLoader)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read one YAML file into a mapping.

    Raises:
        ConfigError: unreadable file, invalid YAML or a top level that is not a mapping.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise ConfigError(f"{p}: cannot read: {err}") from err
    try:
        data = yaml_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: invalid YAML: {err}") from err
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping, got {type(data).__name__}")
    return data


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if _is_dataclass_type(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping")
        return from_mapping(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        last: ConfigError | None = None
        for arg in args:
            try:
                return _convert(value, arg, where)
            except ConfigError as err:
                last = err
        raise last or ConfigError(f"{where}: invalid value {value!r}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{where}: {value!r} is not one of {list(allowed)}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list")
        args = typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            return tuple(_convert(v, a, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        return [_convert(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping")
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):            # .nan / .inf: no setting means that
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


@functools.lru_cache(maxsize=None)
def _type_hints(cls: type) -> dict[str, Any]:
    """typing.get_type_hints of a dataclass, once per class (it dominated loading: the fuzz
    suite loads 10,000 configurations; the answer never changes for a class)."""
    return typing.get_type_hints(cls)


def from_mapping(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build the frozen dataclass `cls` from a mapping.

    Args:
        cls: a dataclass type. data: mapping of field name to value.
        where: "file.yaml: section" prefix for error messages.
    Returns:
        An instance of cls.
    Raises:
        ConfigError: unknown key, wrong type, or a range check of cls failed.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        sub = f"{where}.{key}" if where else str(key)
        if key not in fields:
            raise ConfigError(f"{sub}: unknown key (known: {', '.join(sorted(fields))})")
        kwargs[key] = _convert(value, hints[key], sub)
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}" if where else str(err)) from err
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: {err}") from err


def load_dataclass(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load one YAML file (or one top-level section of it) into the dataclass cls."""
    data = load_yaml(path)
    if section is not None:
        data = data.get(section, {})
        where = f"{path}: {section}"
    else:
        where = f"{path}:"
    return from_mapping(cls, data, where)


def replace_dotted(data: dict[str, Any], dotted_key: str, value: Any) -> dict[str, Any]:
    """Return a deep copy of the nested mapping with `a.b.c` set to value (for --set)."""
    out = copy.deepcopy(data)
    node = out
    parts = dotted_key.split(".")
    for part in parts[:-1]:
        nxt = node.get(part)
        if nxt is None:
            nxt = {}
            node[part] = nxt
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {dotted_key}: {part} is not a section")
        node = nxt
    node[parts[-1]] = value
    return out


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Return base with over laid on top, recursively for nested mappings (deep copies).

    A key of `over` replaces the same key of `base`, except that two mappings merge key by
    key; neither argument is modified (presets under a `controller:` section, a scenario's
    section over a base config, --set overrides over a scenario).
    """
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_set_value(text: str) -> Any:
    """Parse the value of `--set key=value` as YAML (numbers, bools, lists)."""
    try:
        return yaml_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"--set value {text!r}: {err}") from err


def parse_sets(items: list[str] | None) -> list[tuple[str, Any]]:
    """Parse `--set dotted.key=value` strings into (key, value) pairs, values as YAML.

    Raises:
        ConfigError: an item without `=`, or a value that is not valid YAML.
    """
    out = []
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected dotted.key=value")
        out.append((key.strip(), parse_set_value(text)))
    return out
