"""The public enums print readably (README: ``f.category`` shows ``Expression.HAPPY``), while their
wire codes and ``format()`` stay plain integers."""

from __future__ import annotations

from ferhal import Expression
from ferhal.protocol import Encoding, Kind, State


def test_repr_and_str_name_the_member() -> None:
    assert repr(Expression.HAPPY) == "Expression.HAPPY"
    assert str(Expression.HAPPY) == "Expression.HAPPY"
    assert repr(State.ONLINE) == "State.ONLINE"
    assert str(State.FAULT) == "State.FAULT"
    assert repr(Encoding.JPEG) == "Encoding.JPEG"
    assert repr(Kind.STATUS) == "Kind.STATUS"
    # the README's status tuple: (State.ONLINE, 'serial port ...')
    assert repr((State.ONLINE, "x")) == "(State.ONLINE, 'x')"


def test_values_stay_integers() -> None:
    assert Expression.HAPPY == 1 and int(Expression.CONTEMPT) == 7
    assert f"{Expression.HAPPY}" == "1" and f"{State.FAULT:d}" == "2"
    assert "%d" % Expression.SAD == "2"  # noqa: UP031 - the old style, as logging uses it
    assert Expression("happy") is Expression.HAPPY
