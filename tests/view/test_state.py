"""The view's pure core: what the page gets from bus payloads, its bounds, staleness and the timeline window."""

from __future__ import annotations

from ferhal.protocol import Encoding, Expression, ExpressionMessage, FrameMessage, StatusMessage, encode
from ferhal.view.state import MAX_NODES, ViewState

T0 = 1_800_000_000.0


class Clock:
    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> float:
        return self.t


def _frame(seq: int, w: int = 320, h: int = 240) -> bytes:
    return encode(FrameMessage(source="esr9", seq=seq, width=w, height=h, encoding=Encoding.JPEG,
                               data=b"\xff\xd8\xff\xe0" + bytes(16)))


def test_only_the_newest_frame_is_kept_per_camera() -> None:
    st = ViewState(clock=Clock())
    for i in range(100):
        st.ingest("ferhal/frames/esr9", _frame(i))
    assert [k for k in st.versions() if k.startswith("frame:")] == ["frame:esr9"]
    item = st.item("frame:esr9")
    assert item is not None and item["seq"] == 99 and item["image"].startswith("data:image/jpeg;base64,/9j/")


def test_face_box_is_a_fraction_of_the_models_camera() -> None:
    st = ViewState(clock=Clock())
    st.ingest("ferhal/frames/esr9", _frame(1))
    st.ingest("ferhal/expressions/esr9", encode(ExpressionMessage(
        source="esr9", category=Expression.HAPPY, raw=Expression.SAD, face=(80, 60, 160, 120), confidence=0.5)))
    m = st.item("model:esr9")
    assert m is not None
    assert m["box"] == [0.25, 0.25, 0.5, 0.5] and m["category"] == "happy" and m["raw"] == "sad"


def test_robot_item_carries_codes_and_colours() -> None:
    st = ViewState(clock=Clock())
    st.ingest("ferhal/shown/pepper", encode(ExpressionMessage(
        source="pepper", category=Expression.SURPRISE, colours={"FaceLeds": 0xFF8000},
        commands=("fadeRGB FaceLeds 0xFF8000 0.5",))))
    r = st.item("robot:pepper")
    assert r is not None
    assert r["colours"] == {"FaceLeds": "#ff8000"} and r["category"] == "surprise"


def test_bad_payloads_are_dropped_with_a_reason() -> None:
    st = ViewState(clock=Clock())
    st.ingest("ferhal/frames/a", b"\x01\x02")
    st.ingest("ferhal/status/a", b"\x00" * 5000)
    st.ingest("ferhal/frames/b", encode(FrameMessage(source="b", width=2, height=2, encoding=Encoding.PNG,
                                                     data=b"GIF89a....")))
    st.ingest("ferhal/status/c", _frame(3))  # a frame on a status topic
    d = st.item("drops")
    assert d is not None and d["total"] == 4
    text = " ".join(d["counts"])
    assert "undecodable" in text and "oversize" in text and "not an image" in text and "expects another kind" in text
    assert st.frames == {}


def test_node_flood_is_bounded_and_counted() -> None:
    st = ViewState(clock=Clock())
    for i in range(MAX_NODES + 44):
        st.ingest(f"ferhal/status/n{i}", encode(StatusMessage(source=f"n{i}", state=1, stamp=int(T0 * 1e6))))
    nodes = st.item("nodes")
    assert nodes is not None and len(nodes["nodes"]) == 256
    assert st.drops["too many nodes"] == 44


def test_old_statuses_are_stale_and_the_timeline_keeps_60_s() -> None:
    clock = Clock()
    st = ViewState(clock=clock)
    st.ingest("ferhal/status/old", encode(StatusMessage(source="old", state=1, stamp=int((T0 - 20) * 1e6))))
    st.ingest("ferhal/status/new", encode(StatusMessage(source="new", state=2, stamp=int((T0 - 1) * 1e6),
                                                        detail="port lost")))
    rows = {r["node"]: r for r in st.item("nodes")["nodes"]}  # type: ignore[index]
    assert rows["old"]["stale"] is True and rows["new"]["stale"] is False and rows["new"]["state"] == "fault"
    st.ingest("ferhal/expressions/esr9", encode(ExpressionMessage(source="esr9", category=1)))
    clock.t += 30
    st.ingest("ferhal/expressions/esr9", encode(ExpressionMessage(source="esr9", category=2)))
    clock.t += 40
    st.tick()
    pts = st.item("timeline")["points"]  # type: ignore[index]
    assert [(p[1], p[2]) for p in pts] == [("esr9", "sad")] and pts[0][0] == -40.0


def test_a_flood_of_distinct_bad_messages_keeps_the_drop_counts_bounded() -> None:
    """Each bad frame's reason names its seq: 2000 of them must not make 2000 counters (memory, and the
    drops item every browser is sent), yet every one is counted and the last ones are still told."""
    st = ViewState(clock=Clock())
    for i in range(2000):
        st.ingest("ferhal/frames/b", encode(FrameMessage(source="b", seq=i, width=2, height=2,
                                                         encoding=Encoding.PNG, data=b"GIF89a....")))
    d = st.item("drops")
    assert d is not None and d["total"] == 2000
    assert len(d["counts"]) <= 33
    assert d["last"][-1].startswith("frame 1999 of b:")
