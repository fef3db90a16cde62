"""Config machinery: every error names the dotted key, the bad value and what was expected."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass
from typing import Literal

import pytest

from umdepth.config.schema import collect_errors
from umdepth.schema import ConfigError, from_dict, replace_path, spec, to_dict


@dataclass(frozen=True)
class Inner:
    frames_per_drive: int = spec(10, min=3)
    scale: float = spec(1.0, min=0.0, min_exclusive=True, max=4.0)
    mode: Literal["fast", "exact"] = spec("fast")
    sizes: tuple[int, ...] = spec((1, 2), min=1)
    pair: tuple[int, float] = spec((1, 2.0))
    path: str | None = spec(None)


@dataclass(frozen=True)
class Outer:
    name: str = spec("x")
    flag: bool = spec(False)
    inner: Inner = spec(default_factory=Inner)
    weights: dict[str, float] = spec(default_factory=dict)


def _err(data):
    with pytest.raises(ConfigError) as info:
        from_dict(Outer, data, "data")
    return str(info.value)


def test_defaults_and_conversion():
    cfg = from_dict(
        Outer, {"inner": {"frames_per_drive": 5, "scale": 2, "sizes": [3, 4], "pair": [2, 3]}, "weights": {"a": 1}}
    )
    assert cfg.inner.frames_per_drive == 5
    assert cfg.inner.scale == 2.0 and isinstance(cfg.inner.scale, float)
    assert cfg.inner.sizes == (3, 4) and cfg.inner.pair == (2, 3.0)
    assert cfg.weights == {"a": 1.0}
    assert from_dict(Outer, None) == Outer()


def test_frozen():
    cfg = from_dict(Outer, {})
    with pytest.raises(FrozenInstanceError):
        cfg.name = "y"  # type: ignore[misc]


def test_wrong_type_names_path_value_and_expectation():
    assert _err({"inner": {"frames_per_drive": "ten"}}) == 'data.inner.frames_per_drive: expected int, got "ten"'


def test_out_of_range():
    assert _err({"inner": {"frames_per_drive": 2}}) == "data.inner.frames_per_drive: expected int >= 3, got 2"
    assert "data.inner.scale: expected float > 0.0 and <= 4.0, got 0" in _err({"inner": {"scale": 0}})
    assert "data.inner.sizes: expected list of int >= 1" in _err({"inner": {"sizes": [1, 0]}})


def test_unknown_key_lists_known_keys():
    msg = _err({"inner": {"frame_per_drive": 4}})
    assert msg.startswith("data.inner.frame_per_drive: unknown key")
    assert "frames_per_drive" in msg


def test_bool_is_not_int_and_int_is_not_bool():
    assert "expected int" in _err({"inner": {"frames_per_drive": True}})
    assert "expected bool" in _err({"flag": 1})


def test_literal_and_optional_and_tuple_length():
    assert 'expected one of "fast", "exact", got "slow"' in _err({"inner": {"mode": "slow"}})
    assert "expected str or null" in _err({"inner": {"path": 3}})
    assert "data.inner.pair: expected list of 2" in _err({"inner": {"pair": [1]}})
    assert "data.inner: expected mapping (Inner)" in _err({"inner": 3})


def test_to_dict_round_trip():
    cfg = from_dict(Outer, {"inner": {"sizes": [5]}})
    assert from_dict(Outer, to_dict(cfg)) == cfg
    assert to_dict(cfg)["inner"]["sizes"] == [5]


def test_replace_path():
    d = {"a": {"b": 1}}
    replace_path(d, "a.c.d", 2)
    assert d == {"a": {"b": 1, "c": {"d": 2}}}
    with pytest.raises(ConfigError, match="a.b.x: cannot descend"):
        replace_path(d, "a.b.x", 3)


def test_validate_hook_is_prefixed():
    @dataclass(frozen=True)
    class V:
        lo: int = 0
        hi: int = 1

        def validate(self):
            if self.lo >= self.hi:
                raise ConfigError(f"hi: expected > lo ({self.lo}), got {self.hi}")

    with pytest.raises(ConfigError, match=r"^sec.hi: expected > lo \(5\), got 1$"):
        from_dict(V, {"lo": 5}, "sec")


def test_collect_errors_reports_every_problem_with_its_dotted_key():
    data = {
        "flag": "yes",  # wrong type
        "colour": "red",  # unknown key
        "inner": {"frames_per_drive": 2, "sizes": [1, 0, "x"], "pair": [1]},  # range; range and type; length
        "weights": {"a": 1, "b": "heavy"},
    }
    assert collect_errors(Outer, data, "data") == [
        "data.colour: unknown key (known keys of data: flag, inner, name, weights)",
        'data.flag: expected bool (true/false), got "yes"',
        "data.inner.frames_per_drive: expected int >= 3, got 2",
        'data.inner.sizes[2]: expected int, got "x"',
        "data.inner.pair: expected list of 2 [int, float], got 1 items [1]",
        'data.weights.b: expected float, got "heavy"',
    ]
    # the first of them is what from_dict raises
    assert _err({"colour": "red", "flag": "yes"}) == collect_errors(Outer, {"colour": "red", "flag": "yes"}, "data")[0]
    assert collect_errors(Outer, {"inner": {"frames_per_drive": 4}}) == []
    assert collect_errors(Outer, 3) == ["<root>: expected a mapping (Outer), got 3"]


@dataclass(frozen=True)
class Ordered:
    lo: int = 0
    hi: int = 1

    def validate(self):
        if self.lo >= self.hi:
            raise ConfigError(f"hi: expected > lo ({self.lo}), got {self.hi}")


@dataclass(frozen=True)
class Sections:
    a: Ordered = spec(default_factory=Ordered)
    b: Ordered = spec(default_factory=Ordered)
    rows: dict[str, Ordered] = spec(default_factory=dict)
    maybe: Ordered | None = spec(None)


def test_collect_errors_runs_a_validate_hook_once_its_fields_are_valid():
    data = {"a": {"lo": 5}, "b": {"lo": "x", "hi": 0}, "rows": {"r": {"lo": 3}}, "maybe": {"lo": 2, "hi": "y"}}
    assert collect_errors(Sections, data) == [
        "a.hi: expected > lo (5), got 1",
        'b.lo: expected int, got "x"',  # b's hook does not run on a section that is not built
        "rows.r.hi: expected > lo (3), got 1",
        'maybe.hi: expected int, got "y"',
    ]
