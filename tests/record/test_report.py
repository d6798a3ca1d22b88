"""``ferhal report``: what the pictures are drawn from (confusion between two FER sources, rates), and the page."""

from __future__ import annotations

from pathlib import Path

import cv2

from ferhal.protocol import ExpressionMessage, encode
from ferhal.record.report import collect, confusion, rates, write_report
from ferhal.record.writer import SessionWriter

T0 = 1_700_000_000_000_000_000
A = [1, 1, 1, 1, 0, 0, 0, 0]  # happy x4, neutral x4
B = [1, 1, 1, 0, 0, 0, 0, 2]  # one happy seen as neutral, one neutral as sad


def _session(path: Path) -> None:
    w = SessionWriter(path)
    for i in range(8):
        for topic, cats in (("ferhal/expressions/esr9", A), ("ferhal/expressions/mini", B)):
            msg = ExpressionMessage(source=topic.rsplit("/", 1)[1], seq=i, category=cats[i], frame=i,
                                    scores=tuple(1.0 if k == cats[i] else 0.0 for k in range(8)),
                                    stamp=(T0 + i * 100_000_000) // 1000)
            w.add_received(topic, encode(msg), False, T0 + i * 100_000_000 + 20_000_000)
        # a robot's decision carries no scores: not a FER source
        decision = ExpressionMessage(source="pc-a", seq=i, category=A[i], frame=i,
                                     stamp=(T0 + i * 100_000_000) // 1000)
        w.add_received("ferhal/expressions/icub", encode(decision), False, T0 + i * 100_000_000 + 30_000_000)
    w.close()


def test_confusion_between_two_fer_sources(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    _session(f)
    s = collect(str(f))
    assert sorted(s.by_frame) == ["ferhal/expressions/esr9", "ferhal/expressions/mini"]
    m = confusion(s.by_frame["ferhal/expressions/esr9"], s.by_frame["ferhal/expressions/mini"])
    assert m[1][1] == 3 and m[1][0] == 1 and m[0][0] == 3 and m[0][2] == 1 and sum(map(sum, m)) == 8
    assert [round(x) for x in s.latency_ms["ferhal/expressions/esr9"]] == [20] * 8
    assert [round(x) for x in s.latency_ms["ferhal/expressions/icub"]] == [30] * 8

    index = write_report(str(f), tmp_path / "r")
    page = index.read_text()
    assert "8 frames classified by both, 75.0 % agree" in page
    img = cv2.imread(str(tmp_path / "r" / "confusion-1.png"))
    assert img is not None and img.shape[0] > 400
    row = next(x for x in page.split("<tr>") if "ferhal/expressions/mini" in x and "happy" in x)
    assert "happy, neutral, sad" in row  # its expressions in order, changes only


def test_rates_per_second() -> None:
    assert rates([0.1, 0.2, 1.5], 2.0) == [2.0, 1.0]
    assert rates([], 0.0) == [0.0]
