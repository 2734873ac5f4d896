"""Tests of cosim.ssv (SSP 1.0 parameter sets)."""

import pytest

from cosim.errors import BadFileError, MissingFileError
from cosim.ssv import read_ssv, write_ssv


def test_round_trip_types(tmp_path):
    values = {"theta0[1]": 0.1, "seed": 3, "on": True, "off": False, "fault[2].size": -1e-300}
    p = write_ssv(tmp_path / "a" / "b" / "p.ssv", values, name="x")
    back = read_ssv(p)
    assert back == values
    assert [type(v) for v in back.values()] == [float, int, bool, bool, float]
    text = p.read_text()
    assert "SystemStructureParameterValues" in text
    assert '<ssv:Integer value="3"' in text and '<ssv:Boolean value="true"' in text


def test_missing_file(tmp_path):
    with pytest.raises(MissingFileError, match=r"nope\.ssv: parameter set not found"):
        read_ssv(tmp_path / "nope.ssv")


def test_not_xml(tmp_path):
    p = tmp_path / "bad.ssv"
    p.write_text("hello")
    with pytest.raises(BadFileError, match=r"bad\.ssv: not a valid XML parameter set"):
        read_ssv(p)


def test_wrong_root(tmp_path):
    p = tmp_path / "w.ssv"
    p.write_text("<a/>")
    with pytest.raises(BadFileError, match=r"w\.ssv: root element is 'a', expected ssv:ParameterSet"):
        read_ssv(p)


def test_bad_value(tmp_path):
    p = write_ssv(tmp_path / "v.ssv", {"k": 1})
    p.write_text(p.read_text().replace('value="1"', 'value="x1"'))
    with pytest.raises(BadFileError, match=r"v\.ssv: parameter 'k': 'x1' is not a valid Integer"):
        read_ssv(p)


def test_unsupported_type(tmp_path):
    with pytest.raises(TypeError, match=r"parameter 'k': unsupported type str"):
        write_ssv(tmp_path / "t.ssv", {"k": "a"})


def test_non_finite(tmp_path):
    with pytest.raises(ValueError, match=r"parameter 'k': value nan is not finite"):
        write_ssv(tmp_path / "t.ssv", {"k": float("nan")})


from hypothesis import given, settings, strategies as st  # noqa: E402

_names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}(\[[1-9]\])?(\.[a-z]{1,4})?", fullmatch=True)
_values = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.integers(-2**31, 2**31 - 1), st.booleans())


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(_names, _values, max_size=8))
def test_round_trip_property(tmp_path_factory, values):
    p = write_ssv(tmp_path_factory.mktemp("h") / "p.ssv", values)
    back = read_ssv(p)
    assert back == values and [type(v) for v in back.values()] == [type(v) for v in values.values()]
