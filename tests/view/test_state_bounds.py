"""The view core's other bounds: raw-pixel frames as JPEG, a failing decoder, too many sources, unknown items."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from ferhal.protocol import Encoding, Expression, ExpressionMessage, FrameMessage, encode
from ferhal.view import state as state_mod
from ferhal.view.state import MAX_CAMERAS, MAX_MODELS, MAX_ROBOTS, ViewState, image_data_url_check

T0 = 1_800_000_000.0


def _jpeg_frame(source: str, seq: int = 1) -> bytes:
    return encode(FrameMessage(source=source, seq=seq, width=4, height=4, encoding=Encoding.JPEG,
                               data=b"\xff\xd8\xff\xe0" + bytes(16)))


def _decoded(url: str) -> np.ndarray:
    assert url.startswith("data:image/jpeg;base64,")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img


@pytest.mark.parametrize(("encoding", "pixel", "bgr"), [
    (Encoding.RGB8, b"\xff\x00\x00", (0, 0, 255)),  # red given as RGB: red in the picture
    (Encoding.BGR8, b"\xff\x00\x00", (255, 0, 0)),  # the same bytes as BGR: blue
])
def test_raw_colour_frames_are_shown_as_jpeg_with_their_channel_order(encoding, pixel, bgr) -> None:
    st = ViewState(clock=lambda: T0)
    st.ingest("ferhal/frames/cam", encode(FrameMessage(source="cam", width=8, height=8, encoding=encoding,
                                                       data=pixel * 64)))
    item = st.item("frame:cam")
    assert item is not None and item["width"] == 8 and item["height"] == 8
    img = _decoded(item["image"])
    assert img.shape == (8, 8, 3)
    assert np.abs(img[4, 4].astype(int) - np.array(bgr)).max() < 40


def test_a_mono_frame_is_shown_as_a_grey_jpeg() -> None:
    st = ViewState(clock=lambda: T0)
    st.ingest("ferhal/frames/ir", encode(FrameMessage(source="ir", width=8, height=8, encoding=Encoding.MONO8,
                                                      data=bytes([200]) * 64)))
    item = st.item("frame:ir")
    assert item is not None
    img = _decoded(item["image"])
    assert img.ndim == 2 and abs(int(img[4, 4]) - 200) < 10


def test_a_frames_image_is_made_once_however_often_it_is_read(monkeypatch) -> None:
    calls: list[int] = []
    real = state_mod.image_data_url

    def counting(msg: FrameMessage) -> str | None:
        calls.append(msg.seq)
        return real(msg)

    monkeypatch.setattr(state_mod, "image_data_url", counting)
    st = ViewState(clock=lambda: T0)
    st.ingest("ferhal/frames/cam", encode(FrameMessage(source="cam", seq=7, width=2, height=2,
                                                       encoding=Encoding.BGR8, data=bytes(12))))
    first, second = st.item("frame:cam"), st.item("frame:cam")
    assert first is not None and second is not None and first["image"] == second["image"]
    assert calls == [7]


def test_a_decoder_bug_is_a_counted_drop_not_a_crash(monkeypatch) -> None:
    def broken(_payload: bytes) -> object:
        raise KeyError("oops")

    monkeypatch.setattr(state_mod, "decode", broken)
    st = ViewState(clock=lambda: T0)
    st.ingest("ferhal/status/x", b"\xa0")
    d = st.item("drops")
    assert d == {"counts": {"decoder failed: KeyError": 1}, "total": 1,
                 "last": ["decoder failed: KeyError on ferhal/status/x"]}


def test_cameras_beyond_the_bound_are_dropped_known_ones_still_update() -> None:
    st = ViewState(clock=lambda: T0)
    for i in range(MAX_CAMERAS):
        st.ingest(f"ferhal/frames/cam{i}", _jpeg_frame(f"cam{i}"))
    st.ingest("ferhal/frames/extra", _jpeg_frame("extra"))
    st.ingest("ferhal/frames/cam0", _jpeg_frame("cam0", seq=2))
    assert st.item("frame:extra") is None
    item = st.item("frame:cam0")
    assert item is not None and item["seq"] == 2
    assert st.item("drops")["counts"] == {"too many cameras": 1}
    assert MAX_CAMERAS == 16


def _expr(source: str) -> bytes:
    return encode(ExpressionMessage(source=source, category=Expression.HAPPY))


def test_robots_beyond_the_bound_are_dropped() -> None:
    st = ViewState(clock=lambda: T0)
    for i in range(MAX_ROBOTS):
        st.ingest(f"ferhal/shown/r{i}", _expr(f"r{i}"))
    st.ingest("ferhal/shown/extra", _expr("extra"))
    assert st.item("robot:extra") is None and st.item("robot:r15") is not None
    assert st.item("drops")["last"] == ["too many robots on ferhal/shown/extra"]
    assert MAX_ROBOTS == 16


def test_expression_sources_beyond_the_bound_are_dropped_but_a_robots_decisions_are_not_counted() -> None:
    st = ViewState(clock=lambda: T0)
    for i in range(MAX_MODELS):
        st.ingest(f"ferhal/expressions/m{i}", _expr(f"m{i}"))
    st.ingest("ferhal/expressions/extra", _expr("extra"))
    assert st.item("model:extra") is None and st.item("model:m0") is not None
    assert st.item("drops")["counts"] == {"too many expression sources": 1}
    st.ingest("ferhal/shown/pepper", _expr("pepper"))
    st.ingest("ferhal/expressions/pepper", _expr("pepper"))  # a decision for a known robot: neither kept nor dropped
    assert st.item("model:pepper") is None
    assert st.item("drops")["total"] == 1
    assert MAX_MODELS == 16


def test_items_that_do_not_exist_are_none() -> None:
    st = ViewState(clock=lambda: T0)
    assert st.item("frame:nobody") is None
    assert st.item("robot:nobody") is None
    assert st.item("model:nobody") is None
    assert st.item("weather") is None
    assert st.item_json("frame:nobody") is None and st.item_json("weather") is None
    assert st.item_json("drops") == '{"counts":{},"total":0,"last":[]}'


def test_the_cheap_image_check_passes_raw_frames_and_catches_lying_ones() -> None:
    raw = FrameMessage(source="c", width=1, height=1, encoding=Encoding.MONO8, data=b"\x00")
    png = FrameMessage(source="c", width=1, height=1, encoding=Encoding.PNG, data=b"\x89PNG\r\n\x1a\n....")
    fake = FrameMessage(source="c", width=1, height=1, encoding=Encoding.JPEG, data=b"\x89PNG\r\n\x1a\n")
    assert image_data_url_check(raw) is True
    assert image_data_url_check(png) is True
    assert image_data_url_check(fake) is False


def test_a_png_frame_is_passed_to_the_browser_as_it_came() -> None:
    ok, buf = cv2.imencode(".png", np.full((3, 5, 3), 255, np.uint8))
    assert ok
    st = ViewState(clock=lambda: T0)
    st.ingest("ferhal/frames/cam", encode(FrameMessage(source="cam", width=5, height=3, encoding=Encoding.PNG,
                                                       data=buf.tobytes())))
    item = st.item("frame:cam")
    assert item is not None
    assert item["image"] == "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()
    assert item["image"].startswith("data:image/png;base64,iVBORw0KGgo")  # the PNG signature, base64
