"""hil_sim.core.config: one mechanism, one-line messages with the key path for every refusal."""
from __future__ import annotations

from typing import Annotated, Literal

import pytest

from hil_sim.core.config import Config, ConfigError, Count, Range, convert, invalid, load, read_toml


class Part(Config):
    mu: Annotated[float, Range(gt=0.0, le=2.0)]
    n: Count = 1

    def __post_init__(self):
        if self.n > 5:
            raise invalid("n", "an integer <= 5", self.n)


class Doc(Config):
    parts: tuple[Part, ...] = ()
    mode: Literal["a", "b"] = "a"
    gain: float = 0.0
    flag: bool = False
    points: tuple[tuple[float, float], ...] = ()
    extra: dict[str, float] = {}


@pytest.mark.parametrize("data, message", [
    ({"parts": [{"mu": float("nan")}]}, "parts[0].mu: expected a number in (0, 2], got nan"),          # NaN
    ({"gain": float("inf")}, "gain: expected a number, got inf"),                                         # inf
    ({"extra": {"k": float("-inf")}}, "extra.k: expected a number, got -inf"),
    ({"parts": [{"mu": 2.5}]}, "parts[0].mu: expected a number in (0, 2], got 2.5"),                   # range
    ({"parts": [{"mu": 1.0, "n": 0}]}, "parts[0].n: expected an integer >= 1, got 0"),
    ({"parts": [{"mu": "x"}]}, 'parts[0].mu: expected a number in (0, 2], got "x"'),                   # type
    ({"flag": 1}, "flag: expected true or false, got 1"),
    ({"gain": True}, "gain: expected a number, got true"),
    ({"parts": [{"mu": 1.0, "n": 2.0}]}, "parts[0].n: expected an integer >= 1, got 2.0"),
    ({"mode": "c"}, 'mode: expected "a" | "b", got "c"'),
    ({"points": [[1.0, 2.0, 3.0]]}, "points[0]: expected a list of 2 numbers, got [1.0, 2.0, 3.0]"),
    ({"colour": 1}, "colour: expected one of the keys parts, mode, gain, flag, points, extra, got an unknown key"),
    ({"parts": [{}]}, "parts[0].mu: expected a number in (0, 2] (required key), got nothing"),        # missing
    ({"parts": [{"mu": 1.0, "n": 9}]}, "parts[0].n: expected an integer <= 5, got 9"),              # post_init
])
def test_refusals_are_one_line_with_the_key_path(data, message):
    with pytest.raises(ConfigError) as exc:
        convert(data, Doc, "f.toml")
    assert str(exc.value) == f"f.toml: {message}"


def test_good_data_converts_and_ints_are_numbers():
    d = convert({"parts": [{"mu": 1}], "points": [[0, 1]], "gain": 2}, Doc, "f.toml")
    assert d.parts[0].mu == 1.0 and isinstance(d.parts[0].mu, float) and d.points == ((0.0, 1.0),)
    with pytest.raises(AttributeError):
        d.gain = 3.0                                        # frozen


def test_files(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("gain = \n")
    with pytest.raises(ConfigError, match=r"x\.toml: toml: expected valid TOML"):
        read_toml(p)
    with pytest.raises(ConfigError, match=r"nope\.toml: file: expected an existing setup file"):
        load(tmp_path / "nope.toml", Doc, "setup file")
    p.write_text("gain = nan\n")
    with pytest.raises(ConfigError, match=r"x\.toml: gain: expected a number, got nan"):
        load(p, Doc)
