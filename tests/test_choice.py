from __future__ import annotations

import pytest

from uwbswarm.choice import Choice, IntChoice
from uwbswarm.errors import ConfigError
from uwbswarm.ranging import ZhangEnvironment
from uwbswarm.solvers import Method


class Colour(Choice):
    __label__ = "colour"

    RED = "red"
    DARK_BLUE = "dark-blue"


class Code(IntChoice):
    __label__ = "code"

    ONE = 1
    TWO_WAY = 2


def test_int_choice_parses_member_names() -> None:
    assert Code.parse(Code.ONE) is Code.ONE and Code(2) is Code.TWO_WAY
    assert Code.parse(" two-way ") is Code.TWO_WAY
    with pytest.raises(ConfigError, match=r"unknown code '3'; expected one of ONE, TWO_WAY"):
        Code.parse("3")


def test_members_and_values_parse() -> None:
    assert Colour.parse(Colour.RED) is Colour.RED
    assert Colour.parse(" Dark-Blue ") is Colour.DARK_BLUE
    assert [c.value for c in Colour] == ["red", "dark-blue"]  # __label__ is not a member


def test_among_narrows_the_valid_members() -> None:
    assert Colour.parse("red", among=(Colour.RED,)) is Colour.RED
    with pytest.raises(ConfigError, match=r"unknown colour 'red'; expected one of dark-blue$"):
        Colour.parse("red", among=[Colour.DARK_BLUE])
    with pytest.raises(ConfigError, match=r"expected one of dark-blue$"):
        Colour.parse(Colour.RED, among=[Colour.DARK_BLUE])
    with pytest.raises(ConfigError, match=r"unknown code 'one'; expected one of TWO_WAY$"):
        Code.parse("one", among=[Code.TWO_WAY])


def test_unknown_value_lists_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown colour 'green'; expected one of red, dark-blue"):
        Colour.parse("green")


@pytest.mark.parametrize(
    ("text", "expected"),
    [("closed_form", Method.CLOSED_FORM), ("GN", Method.GN), ("anchor-ref", Method.ANCHOR_REF)],
)
def test_method_aliases(text: str, expected: Method) -> None:
    assert Method.parse(text) is expected


@pytest.mark.parametrize("text", ["0", "outdoor", "Environment0"])
def test_environment_aliases(text: str) -> None:
    assert ZhangEnvironment.parse(text) is ZhangEnvironment.OUTDOOR
