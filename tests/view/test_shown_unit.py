"""ferhal.shown: the robot a driver node speaks for, and the message built from what its driver reports."""

from __future__ import annotations

from ferhal.protocol import Expression, ExpressionMessage, decode, encode
from ferhal.shown import Shown, ShownPublisher, robot_name, shown_message, shown_topic


def test_robot_is_the_last_level_of_a_plain_topic() -> None:
    assert robot_name("ferhal/expressions/icub", "fallback") == "icub"
    assert robot_name("lab/robots/pepper2", "pepper") == "pepper2"
    assert robot_name("ferhal/expressions/+", "icub") == "icub"
    assert robot_name("ferhal/#", "pepper") == "pepper"
    assert shown_topic("icub") == "ferhal/shown/icub"


def test_shown_message_keeps_the_decisions_stamp_and_category() -> None:
    decision = ExpressionMessage(source="pc-a", seq=9, stamp=1_700_000_000_000_000, category=Expression.SAD, frame=5)
    m = shown_message("icub", decision, Shown(commands=("L02", "R02", "M38")), seq=4, shown_at=1_700_000_000_040_000)
    assert (m.source, m.seq, m.stamp, m.category, m.frame) == ("icub", 4, decision.stamp, Expression.SAD, 5)
    assert m.commands == ("L02", "R02", "M38") and m.colours is None and m.shown_at == 1_700_000_000_040_000
    assert decode(encode(m)) == m


class _Bus:
    def __init__(self) -> None:
        self.sent: list[tuple[str, object, bool]] = []

    def publish(self, topic: str, msg: object, qos: int = 0, retain: bool = False) -> bool:
        self.sent.append((topic, msg, retain))
        return True


class _Driver:
    def __init__(self, shown: object) -> None:
        self.shown = shown

    def last_shown(self) -> object:
        return self.shown


def test_publisher_sends_retained_and_survives_a_bad_report() -> None:
    bus = _Bus()
    pub = ShownPublisher(bus, "pepper")
    d = ExpressionMessage(source="pc-a", category=Expression.HAPPY)
    assert pub.publish(d, _Driver(Shown(colours={"FaceLeds": 0x00FF00})))
    topic, msg, retain = bus.sent[0]
    assert topic == "ferhal/shown/pepper" and retain is True
    assert isinstance(msg, ExpressionMessage) and msg.colour_map == {"FaceLeds": 0x00FF00}
    assert not pub.publish(d, _Driver(Shown(colours={"FaceLeds": 1 << 24})))  # out of range: logged, not raised
    assert pub.publish(d, object())  # a driver without the hook: the category alone
    assert bus.sent[-1][1].commands is None and bus.sent[-1][1].seq == 1
