"""Every user-visible error of a model's ``ferhal.*`` metadata (ferhal/fer/metadata.py): provoked, message checked.

The good base below is written out literally (a mini-Xception-like model, docs/HARDWARE.md §4: 7 labels,
64x64 grey input, x/255); each case breaks one key.
"""

from __future__ import annotations

import pytest

from ferhal import Expression, ModelError
from ferhal.fer.metadata import ModelInfo

GOOD = {
    "ferhal.format": "1",
    "ferhal.name": "mini",
    "ferhal.labels": "angry,disgust,fear,happy,sad,surprise,neutral",
    "ferhal.categories": "anger,disgust,fear,happy,sad,surprise,neutral",
    "ferhal.input_size": "64x64",
    "ferhal.color": "grey",
    "ferhal.scale": "x/255",
    "ferhal.scores": "predictions",
}


def test_the_good_base_reads() -> None:
    info = ModelInfo.from_props(dict(GOOD, **{"ferhal.crop_margin": "0.25", "ferhal.source": "fer 25.10.3"}))
    assert info.input_size == (64, 64) and info.channels == 1 and info.heads == 1
    assert info.categories[0] == Expression.ANGER and info.categories[-1] == Expression.NEUTRAL
    assert info.crop_margin == 0.25 and info.extra == {"source": "fer 25.10.3"}
    assert info.scaling()(255.0) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"ferhal.format": None}, "m.onnx: no ferhal metadata (metadata_props key 'ferhal.format' is missing)"),
        ({"ferhal.format": "2"}, "m.onnx: ferhal.format='2': this ferhal reads format '1'"),
        ({"ferhal.labels": None}, "m.onnx: metadata key ferhal.labels is missing or empty"),
        ({"ferhal.scale": "  "}, "m.onnx: metadata key ferhal.scale is missing or empty"),
        ({"ferhal.heads": "three"}, "m.onnx: ferhal.heads='three': must be an integer"),
        ({"ferhal.crop_pad": "1.5"}, "m.onnx: ferhal.crop_pad='1.5': must be an integer"),
        ({"ferhal.crop_margin": "wide"}, "m.onnx: ferhal.crop_margin='wide': must be a number"),
        ({"ferhal.crop_margin": "nan"}, "m.onnx: ferhal.crop_margin='nan': must be a number"),
        ({"ferhal.crop_margin": "2.5"}, "m.onnx: ferhal.crop_margin=2.5: must be a fraction of the box side, 0..2"),
        ({"ferhal.categories": "anger,disgust,fear,happy,sad,surprise,bored"}, "m.onnx: ferhal.categories: "),
        ({"ferhal.categories": None}, "m.onnx: metadata key ferhal.categories is missing or empty"),
        ({"ferhal.categories": " "}, "m.onnx: metadata key ferhal.categories is missing or empty"),
        ({"ferhal.input_size": "64"}, "m.onnx: ferhal.input_size='64': must be WIDTHxHEIGHT"),
        ({"ferhal.input_size": "64xabc"}, "m.onnx: ferhal.input_size='64xabc': must be WIDTHxHEIGHT"),
        ({"ferhal.input_size": "0x64"}, "m.onnx: ferhal.input_size=0x64: each side must be 1..4096"),
        ({"ferhal.input_size": "4097x64"}, "m.onnx: ferhal.input_size=4097x64: each side must be 1..4096"),
        ({"ferhal.color": "cmyk"}, "m.onnx: ferhal.color='cmyk': must be one of grey, bgr, rgb"),
        ({"ferhal.layout": "chwn"}, "m.onnx: ferhal.layout='chwn': must be one of nchw, nhwc"),
        ({"ferhal.scores_kind": "odds"}, "m.onnx: ferhal.scores_kind='odds': must be one of probabilities, logits"),
        ({"ferhal.heads": "0"}, "m.onnx: ferhal.heads=0: must be 1..64"),
        ({"ferhal.heads": "65"}, "m.onnx: ferhal.heads=65: must be 1..64"),
        ({"ferhal.affect": "affect"}, "m.onnx: ferhal.affect_labels is empty but ferhal.affect names an output"),
        ({"ferhal.affect": "affect", "ferhal.affect_labels": "valence,joy"},
         "m.onnx: ferhal.affect_labels has 'joy': each must be one of valence, arousal"),
        ({"ferhal.crop_grow": "-1"}, "m.onnx: ferhal.crop_pad=0, crop_grow=-1: must be >= 0"),
        ({"ferhal.labels": "a,b"}, "m.onnx: ferhal.categories has 7 entries but ferhal.labels has 2: they must pair"),
        ({"ferhal.scale": "x*x"}, "m.onnx: ferhal.scale='x*x': x*x is not affine"),
        ({"ferhal.arousal": "1/x"}, "m.onnx: ferhal.arousal='1/x': division by an expression in x is not affine"),
    ],
)
def test_each_bad_key_is_named_in_one_line(change: dict[str, str | None], message: str) -> None:
    props = dict(GOOD)
    for k, v in change.items():
        if v is None:
            props.pop(k)
        else:
            props[k] = v
    with pytest.raises(ModelError) as info:
        ModelInfo.from_props(props, where="m.onnx")
    text = str(info.value)
    assert text.startswith(message), text
    assert "\n" not in text
    assert text.count("m.onnx: ") == 1  # the file named once, not once per layer


def test_direct_construction_errors_without_a_file_name() -> None:
    with pytest.raises(ModelError, match=r"^ferhal.labels is empty: need one label per model output class$"):
        ModelInfo(labels=(), categories=(), input_size=(1, 1), color="grey", scale="x", scores="s")
    with pytest.raises(ModelError, match=r"^ferhal.scores is empty: must name the output tensor"):
        ModelInfo(labels=("a",), categories=(Expression.HAPPY,), input_size=(1, 1), color="grey", scale="x",
                  scores="")


def test_to_props_writes_the_keys_back_with_the_old_crop_keys_or_the_margin() -> None:
    old = ModelInfo.from_props(dict(GOOD, **{"ferhal.crop_pad": "4", "ferhal.crop_grow": "2", "ferhal.input": "x"}))
    props = old.to_props()
    assert (props["ferhal.crop_pad"], props["ferhal.crop_grow"], props["ferhal.input"]) == ("4", "2", "x")
    assert "ferhal.crop_margin" not in props
    assert ModelInfo.from_props(props) == old
    new = ModelInfo.from_props(dict(GOOD, **{"ferhal.crop_margin": "0.25"})).to_props()
    assert new["ferhal.crop_margin"] == "0.25" and "ferhal.crop_pad" not in new and "ferhal.input" not in new


def test_never_outputs_names_the_categories_no_label_maps_to() -> None:
    from ferhal.fer.metadata import never_outputs

    assert never_outputs(ModelInfo.from_props(GOOD)) == ["contempt"]  # 7 labels: contempt is missing
