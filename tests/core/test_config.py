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


def test_read_toml_parses_the_same_bytes_once_and_hands_out_copies(tmp_path, monkeypatch):
    """The same document's bytes are parsed once per process (the in-process bench's nodes read
    the same calibration six times, a campaign's forks read what their fork server parsed); each
    read gets its own copy, and other bytes are parsed anew."""
    import tomllib

    from hil_sim.core import config

    p = tmp_path / "doc.toml"
    p.write_text('name = "once"\n[t]\nl = [1, {y = 2.5}]\nwhen = 1979-05-27T07:32:00Z\n')
    first = read_toml(p)
    parses = []
    real = tomllib.loads
    monkeypatch.setattr(config.tomllib, "loads", lambda s: parses.append(s) or real(s))
    again = read_toml(p)
    assert parses == [] and again == first == real(p.read_text())
    assert again is not first and again["t"] is not first["t"] and again["t"]["l"][1] is not first["t"]["l"][1]
    again["t"]["l"].append(3)                           # a reader's change stays its own
    assert read_toml(p) == first
    p.write_text('name = "twice"\n')
    assert read_toml(p) == {"name": "twice"} and len(parses) == 1
    p.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"doc\.toml: toml: expected valid TOML"):
        read_toml(p)
