"""Following one face across frames by box overlap: two faces crossing, a bigger face arriving, a face lost."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ferhal import ConfigError, Expression
from ferhal.fer import Recognizer
from ferhal.fer.node import FerNode
from ferhal.fer.tracking import FaceTracker, iou
from ferhal.protocol import Encoding, FrameMessage, now_us


def test_iou_of_literal_boxes():
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 10, 10), (10, 0, 10, 10)) == 0.0


def test_two_faces_crossing_each_other_exactly():
    """A goes right, B goes left on the same row, same size; they coincide at x=100 and part again."""
    t = FaceTracker("largest")
    followed = []
    for k in range(11):
        a, b = (20 * k, 50, 60, 60), (200 - 20 * k, 50, 60, 60)
        boxes = [b, a] if k % 2 else [a, b]  # the detector's order says nothing
        i = t.update(boxes, 320, 240)
        followed.append(boxes[i])
    assert followed == [(20 * k, 50, 60, 60) for k in range(11)]  # always A, also after they met


def test_a_bigger_face_does_not_steal_the_track():
    t = FaceTracker("largest")
    assert t.update([(10, 10, 50, 50)], 320, 240) == 0 and t.new_track
    assert t.update([(200, 10, 90, 90), (12, 10, 50, 50)], 320, 240) == 1 and not t.new_track


def test_a_lost_face_is_waited_for_then_replaced():
    t = FaceTracker("largest", max_missed=2)
    t.update([(10, 10, 50, 50)], 320, 240)
    other = [(200, 100, 60, 60)]
    assert t.update(other, 320, 240) is None and t.update(other, 320, 240) is None  # 2 frames: still waiting
    assert t.update(other, 320, 240) == 0 and t.new_track  # the third: follow the other face


def test_center_picks_the_middle_face_first():
    t = FaceTracker("center")
    assert t.update([(0, 0, 100, 100), (140, 100, 40, 40)], 320, 240) == 1


def test_bad_policy_is_a_config_error():
    with pytest.raises(ConfigError, match="track='left': must be one of largest, center"):
        FaceTracker("left")


def _head(faces_dir, name, box):
    img = cv2.imread(str(faces_dir / name))
    x, y, w, h = box
    return img[y : y + h, x : x + w]


def test_fer_node_follows_one_person_while_another_crosses_and_grows(faces_dir):
    """Real frames, real YuNet and model: the astronaut (happy) walks right along the top, Grace Hopper
    (neutral) walks left along the bottom, crossing under her, and comes closer (grows past the astronaut's
    size). The old per-frame rule (largest face in each frame) switched to Grace Hopper; the node stays on
    the astronaut."""
    happy = _head(faces_dir, "astronaut.png", (150, 30, 150, 180))
    neutral = _head(faces_dir, "grace_hopper.jpg", (140, 70, 260, 300))
    rec = Recognizer.load("default")
    node = FerNode(rec, track="largest")
    seen = []
    for k in range(12):
        frame = np.full((480, 640, 3), 90, np.uint8)
        a = cv2.resize(happy, (130, 156))
        frame[10:166, 20 + 40 * k : 150 + 40 * k] = a
        hb = 90 + 12 * k  # Grace Hopper grows from 90 to 222 px high
        b = cv2.resize(neutral, (round(hb * 260 / 300), hb))
        bx = 520 - 40 * k - b.shape[1] // 2
        frame[470 - hb : 470, max(0, bx) : bx + b.shape[1]] = b[:, max(0, -bx) :]
        data = frame.tobytes()
        msg = node.process(
            FrameMessage(source="cam0", seq=k, stamp=now_us(), width=640, height=480, encoding=Encoding.BGR8, data=data)
        )
        assert msg is not None, k
        faces = rec(frame)
        assert len(faces) == 2, k
        seen.append((msg.raw, msg.face, faces[0].box[1] > 200))
    assert [r for r, _, _ in seen] == [Expression.HAPPY] * 12
    assert all(face[1] < 200 for _, face, _ in seen)  # the face followed stays on the top row
    assert [x for _, (x, _, _, _), _ in seen] == sorted(x for _, (x, _, _, _), _ in seen)  # moving right
    assert seen[-1][2]  # by the end Grace Hopper's face is the largest in the frame
