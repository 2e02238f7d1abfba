"""A faster __init__ for frozen dataclasses built at every control step.

A frozen dataclass's generated __init__ sets each field through object.__setattr__ (to get
past its own frozen __setattr__): about 0.25 us a field in CPython 3.11, 4 us for the
16 fields of ControlOutput. The lockstep run builds several such records per step
(docs/campaigns.md, "Performance"). `fast_init` gives the class an __init__ with the same
signature (defaults, default factories, __post_init__) that writes the instance's __dict__
directly; the class stays frozen (assignment still raises), and its eq, hash and repr are
the dataclass's own.
"""
from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def fast_init(cls: type[T]) -> type[T]:
    """Class decorator, applied above @dataclass(frozen=True): replace the generated __init__.

    Raises:
        TypeError: not a frozen dataclass with a __dict__, or a field the fast __init__
            does not handle (init=False, keyword-only, InitVar).
    """
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" in cls.__dict__:
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen dataclass with a __dict__")
    if any(isinstance(v, dataclasses.InitVar) for v in cls.__dict__.get("__annotations__", {}).values()):
        raise TypeError(f"fast_init: {cls.__name__} has an InitVar")
    names: dict[str, Any] = {"MISSING": dataclasses.MISSING}
    args, body = [], []
    for f in dataclasses.fields(cls):
        if not f.init or f.kw_only:
            raise TypeError(f"fast_init: {cls.__name__}.{f.name}: init=False or keyword-only field")
        if f.default is not dataclasses.MISSING:
            names[f"_d_{f.name}"] = f.default
            args.append(f"{f.name}=_d_{f.name}")
            body.append(f"    _fi_d[{f.name!r}] = {f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            names[f"_f_{f.name}"] = f.default_factory
            args.append(f"{f.name}=MISSING")
            body.append(f"    _fi_d[{f.name!r}] = _f_{f.name}() if {f.name} is MISSING else {f.name}")
        else:
            args.append(f.name)
            body.append(f"    _fi_d[{f.name!r}] = {f.name}")
    if hasattr(cls, "__post_init__"):
        body.append("    _fi_self.__post_init__()")
    src = f"def __init__(_fi_self, {', '.join(args)}):\n    _fi_d = _fi_self.__dict__\n" + "\n".join(body or ["    pass"])
    exec(src, names)          # noqa: S102  (source built above from the field names only)
    init = names["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__dataclass_init__ = cls.__init__      # the generated one, for tests and comparison
    cls.__init__ = init
    return cls
