"""rtctl.core.schema: one-line errors naming the key and the allowed range."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from rtctl.core.errors import ConfigError
from rtctl.core.schema import from_mapping, meta, to_mapping


@dataclass(frozen=True)
class Inner:
    gain: float = field(default=1.0, metadata=meta(0.0, None, lo_open=True))


@dataclass(frozen=True)
class Outer:
    rate_hz: float = field(default=1000.0, metadata=meta(1.0, 10000.0))
    segments: int = field(default=19, metadata=meta(4, None))
    mode: Literal["a", "b"] = "a"
    flag: bool = False
    inner: Inner = field(default_factory=Inner)
    box: tuple[float, float] = (0.2, 0.4)


def test_defaults_and_roundtrip():
    o = from_mapping(Outer, {"rate_hz": 500, "inner": {"gain": 2}})
    assert o.rate_hz == 500.0 and isinstance(o.rate_hz, float)
    assert o.inner.gain == 2.0
    assert from_mapping(Outer, to_mapping(o)) == o


@pytest.mark.parametrize("data, fragment", [
    ({"rate": 1}, "unknown key cfg.rate; allowed keys: box, flag, inner, mode, rate_hz, segments"),
    ({"rate_hz": 0.5}, "cfg.rate_hz = 0.5 is out of range; allowed: >= 1 and <= 10000"),
    ({"rate_hz": "fast"}, "cfg.rate_hz = 'fast' has the wrong type; expected a number"),
    ({"rate_hz": float("nan")}, "cfg.rate_hz = nan must be a finite number"),
    ({"segments": 3}, "cfg.segments = 3 is out of range; allowed: >= 4"),
    ({"segments": 4.5}, "expected an integer"),
    ({"mode": "c"}, "cfg.mode = 'c' is not allowed; use one of 'a', 'b'"),
    ({"flag": 1}, "expected true or false"),
    ({"inner": {"gain": 0.0}}, "cfg.inner.gain = 0.0 is out of range; allowed: > 0"),
    ({"inner": {"gian": 1}}, "unknown key cfg.inner.gian"),
    ({"inner": 3}, "cfg.inner must be a table"),
    ({"box": [1.0]}, "cfg.box must have 2 elements"),
])
def test_errors_are_one_line_and_name_the_key(data, fragment):
    with pytest.raises(ConfigError) as e:
        from_mapping(Outer, data, where="cfg")
    msg = str(e.value)
    assert fragment in msg
    assert "\n" not in msg
