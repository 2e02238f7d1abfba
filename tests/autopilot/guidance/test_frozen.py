"""fast_init: the faster __init__ of the per-step frozen records builds what the dataclass's own does."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from autopilot.control.eso import EsoEstimate
from autopilot.control.heading import HeadingOutput
from autopilot.control.path_controller import ControlOutput
from autopilot.guidance.backstepping import GuidanceOutput
from autopilot.guidance.frozen import fast_init
from autopilot.guidance.prediction import PredictionInput
from autopilot.guidance.track import TrackPoint

RECORDS = [ControlOutput, GuidanceOutput, PredictionInput, HeadingOutput, EsoEstimate, TrackPoint]


def _by_dataclass_init(cls, *args, **kwargs):
    obj = object.__new__(cls)
    cls.__dataclass_init__(obj, *args, **kwargs)
    return obj


@pytest.mark.parametrize("cls", RECORDS)
def test_fast_init_builds_the_same_record_and_it_stays_frozen(cls):
    required = [f for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
    args = [0.5 + i for i, _ in enumerate(required)]
    fast, slow = cls(*args), _by_dataclass_init(cls, *args)
    assert fast == slow and repr(fast) == repr(slow) and hash(fast) == hash(slow)
    assert vars(fast) == vars(slow)                 # defaults of the optional fields too
    everything = [1.5 + i for i, _ in enumerate(dataclasses.fields(cls))]
    assert vars(cls(*everything)) == vars(_by_dataclass_init(cls, *everything))
    kw = {f.name: 2.5 + i for i, f in enumerate(required)}
    assert cls(**kw) == _by_dataclass_init(cls, **kw)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(fast, required[0].name, 1.0)
    with pytest.raises(TypeError):
        cls(*args, no_such_field=1.0)


def test_fast_init_keeps_default_factories_and_post_init():
    seen = []

    @fast_init
    @dataclass(frozen=True)
    class Rec:
        a: float
        b: tuple = (1, 2)
        c: list = field(default_factory=list)

        def __post_init__(self) -> None:
            seen.append(self.a)
            if self.a < 0.0:
                raise ValueError("a < 0")

    r1, r2 = Rec(1.0), Rec(2.0, c=[3])
    assert (r1.b, r1.c, r2.c) == ((1, 2), [], [3])
    assert r1.c is not Rec(4.0).c                   # a new list each time, as the factory gives
    assert seen == [1.0, 2.0, 4.0]
    with pytest.raises(ValueError):
        Rec(-1.0)


def test_fast_init_refuses_what_it_does_not_handle():
    @dataclass
    class Mutable:
        a: float

    @dataclass(frozen=True)
    class KwOnly:
        a: float = field(kw_only=True, default=0.0)

    @dataclass(frozen=True, slots=True)
    class Slotted:
        a: float

    for cls in (Mutable, KwOnly, Slotted):
        with pytest.raises(TypeError):
            fast_init(cls)
