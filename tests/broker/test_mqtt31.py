"""MQTT 3.1 clients (protocol name 'MQIsdp', level 3; old firmware libraries default to it) are served,
on both brokers: CONNACK 0, pub/sub, an empty client id refused with 0x02, no session-present flag."""

from __future__ import annotations

from broker_helpers import Raw, uid

from ferhal.broker import codec


def _connect31(r: Raw, client_id: str, clean: bool = True, **kw) -> codec.Connack:
    r.send_packet(codec.Connect(client_id=client_id, clean_session=clean, keep_alive=30, protocol_name="MQIsdp",
                                protocol_level=3, **kw))
    ack = r.read()
    assert isinstance(ack, codec.Connack), ack
    return ack


def test_mqtt31_client_is_accepted_and_served(broker, raw_factory) -> None:
    t = uid("v31")
    sub = raw_factory(broker.port)
    assert _connect31(sub, uid("old")) == codec.Connack(0, False)
    sub.send_packet(codec.Subscribe(1, [(t + "/#", 1)]))
    assert sub.read() == codec.Suback(1, [1])
    pub = raw_factory(broker.port)
    assert pub.connect(uid("new")).return_code == 0  # a 3.1.1 client on the same broker
    pub.send_packet(codec.Publish(t + "/a", b"hello 3.1", qos=1, packet_id=7))
    assert pub.read() == codec.Puback(7)
    got = sub.read()
    assert isinstance(got, codec.Publish) and got.topic == t + "/a" and got.payload == b"hello 3.1" and got.qos == 1
    sub.send_packet(codec.Puback(got.packet_id))
    sub.send_packet(codec.Pingreq())
    assert isinstance(sub.read(), codec.Pingresp)


def test_mqtt31_will_is_published(broker, raw_factory) -> None:
    t = uid("v31will")
    w = raw_factory(broker.port)
    w.connect(uid("watch"))
    w.send_packet(codec.Subscribe(1, [(t, 0)]))
    assert isinstance(w.read(), codec.Suback)
    old = raw_factory(broker.port)
    assert _connect31(old, uid("old"), will_topic=t, will_payload=b"gone", will_qos=0).return_code == 0
    old.close()
    got = w.read()
    assert isinstance(got, codec.Publish) and got.payload == b"gone"


def test_mqtt31_empty_client_id_is_identifier_rejected(broker, raw_factory) -> None:
    r = raw_factory(broker.port)
    assert _connect31(r, "") == codec.Connack(codec.ConnackCode.IDENTIFIER_REJECTED, False)
    assert r.closed_by_broker()


def test_mqtt31_persistent_session_has_no_present_flag(broker, raw_factory) -> None:
    """3.1 has no session-present bit (the CONNACK's first byte is reserved): it stays 0."""
    cid = uid("old")
    r = raw_factory(broker.port)
    assert _connect31(r, cid, clean=False).return_code == 0
    r.send_packet(codec.Disconnect())
    assert r.closed_by_broker()
    r2 = raw_factory(broker.port)
    assert _connect31(r2, cid, clean=False) == codec.Connack(0, False)


def test_wrong_level_for_the_name_gets_0x01(broker, raw_factory) -> None:
    r = raw_factory(broker.port)
    r.send_packet(codec.Connect(client_id=uid("x"), protocol_name="MQIsdp", protocol_level=4))
    assert r.read() == codec.Connack(codec.ConnackCode.BAD_PROTOCOL_VERSION, False)
    r2 = raw_factory(broker.port)
    r2.send_packet(codec.Connect(client_id=uid("x"), protocol_name="MQTT", protocol_level=3))
    assert r2.read() == codec.Connack(codec.ConnackCode.BAD_PROTOCOL_VERSION, False)
