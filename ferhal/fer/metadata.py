"""What a FER model is, read from and written to an ONNX file's ``metadata_props`` (``ferhal.*`` keys)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ferhal.errors import ModelError
from ferhal.protocol.categories import Expression

from .scaling import Affine, parse_affine

PREFIX = "ferhal."
FORMAT = "1"
COLORS = ("grey", "bgr", "rgb")
LAYOUTS = ("nchw", "nhwc")
SCORE_KINDS = ("probabilities", "logits")
AFFECT_NAMES = ("valence", "arousal")


def _split(text: str) -> list[str]:
    return [p.strip() for p in text.split(",") if p.strip()]


@dataclass(frozen=True)
class ModelInfo:
    """The metadata ferhal needs to run a FER model; see the README's key table for each field."""

    labels: tuple[str, ...]
    categories: tuple[Expression, ...]
    input_size: tuple[int, int]  # (width, height)
    color: str
    scale: str
    scores: str
    name: str = "model"
    input: str = ""
    layout: str = "nchw"
    heads: int = 1
    scores_kind: str = "probabilities"
    affect: str = ""
    affect_labels: tuple[str, ...] = ()
    arousal: str = "x"
    crop_pad: int = 0
    crop_square: bool = False
    crop_grow: int = 0
    crop_margin: float | None = None  # fraction of the box side per side; None = the old pixel crop (pad, grow)
    extra: dict[str, str] = field(default_factory=dict)  # provenance and anything else, kept verbatim

    def __post_init__(self) -> None:
        if not self.labels:
            raise ModelError("ferhal.labels is empty: need one label per model output class")
        if len(self.categories) != len(self.labels):
            raise ModelError(
                f"ferhal.categories has {len(self.categories)} entries but ferhal.labels has "
                f"{len(self.labels)}: they must pair one to one"
            )
        w, h = self.input_size
        if not (1 <= w <= 4096 and 1 <= h <= 4096):
            raise ModelError(f"ferhal.input_size={w}x{h}: each side must be 1..4096")
        if self.color not in COLORS:
            raise ModelError(f"ferhal.color={self.color!r}: must be one of {', '.join(COLORS)}")
        if self.layout not in LAYOUTS:
            raise ModelError(f"ferhal.layout={self.layout!r}: must be one of {', '.join(LAYOUTS)}")
        if self.scores_kind not in SCORE_KINDS:
            raise ModelError(
                f"ferhal.scores_kind={self.scores_kind!r}: must be one of {', '.join(SCORE_KINDS)}"
            )
        if not 1 <= self.heads <= 64:
            raise ModelError(f"ferhal.heads={self.heads}: must be 1..64")
        if not self.scores:
            raise ModelError("ferhal.scores is empty: must name the output tensor with the class scores")
        if self.affect and not self.affect_labels:
            raise ModelError("ferhal.affect_labels is empty but ferhal.affect names an output")
        for lab in self.affect_labels:
            if lab not in AFFECT_NAMES:
                raise ModelError(
                    f"ferhal.affect_labels has {lab!r}: each must be one of {', '.join(AFFECT_NAMES)}"
                )
        if self.crop_pad < 0 or self.crop_grow < 0:
            raise ModelError(f"ferhal.crop_pad={self.crop_pad}, crop_grow={self.crop_grow}: must be >= 0")
        if self.crop_margin is not None and not 0.0 <= self.crop_margin <= 2.0:
            raise ModelError(f"ferhal.crop_margin={self.crop_margin}: must be a fraction of the box side, 0..2")
        self.scaling()  # validate the formulas now, not at the first frame
        self.arousal_map()

    @property
    def channels(self) -> int:
        """Input channels: 1 for grey, 3 for colour."""
        return 1 if self.color == "grey" else 3

    def scaling(self) -> Affine:
        """The pixel scaling as ``a*x+b``."""
        return parse_affine(self.scale, "ferhal.scale")

    def arousal_map(self) -> Affine:
        """The per-head arousal map (then clipped to [0, 1])."""
        return parse_affine(self.arousal, "ferhal.arousal")

    @classmethod
    def from_props(cls, props: dict[str, str], where: str = "model") -> ModelInfo:
        """Read the ``ferhal.*`` metadata; ModelError naming ``where`` and the key if it is missing or bad."""
        keys = {k[len(PREFIX) :]: v for k, v in props.items() if k.startswith(PREFIX)}
        if "format" not in keys:
            raise ModelError(
                f"{where}: no ferhal metadata (metadata_props key 'ferhal.format' is missing); "
                "a FER model must say what it is: labels, categories, input size, colour, scale, outputs "
                "(see the README, section fer)"
            )
        if keys["format"] != FORMAT:
            raise ModelError(
                f"{where}: ferhal.format={keys['format']!r}: this ferhal reads format {FORMAT!r}"
            )

        def need(key: str) -> str:
            if key not in keys or not keys[key].strip():
                raise ModelError(f"{where}: metadata key ferhal.{key} is missing or empty")
            return keys[key].strip()

        def as_int(key: str, default: int) -> int:
            if key not in keys:
                return default
            try:
                return int(keys[key])
            except ValueError:
                raise ModelError(f"{where}: ferhal.{key}={keys[key]!r}: must be an integer") from None

        def as_float(key: str) -> float | None:
            if key not in keys:
                return None
            try:
                value = float(keys[key])
            except ValueError:
                raise ModelError(f"{where}: ferhal.{key}={keys[key]!r}: must be a number") from None
            if value != value:  # NaN
                raise ModelError(f"{where}: ferhal.{key}={keys[key]!r}: must be a number")
            return value

        try:
            cats = tuple(Expression.from_name(c) for c in _split(need("categories")))
        except ModelError:
            raise
        except Exception as exc:  # FerhalError from Expression.from_name
            raise ModelError(f"{where}: ferhal.categories: {exc}") from None
        size = need("input_size").lower().split("x")
        try:
            w, h = (int(s) for s in size)
        except ValueError:
            raise ModelError(
                f"{where}: ferhal.input_size={keys['input_size']!r}: must be WIDTHxHEIGHT"
            ) from None
        known = {
            "format",
            "name",
            "labels",
            "categories",
            "input",
            "input_size",
            "color",
            "layout",
            "scale",
            "heads",
            "scores",
            "scores_kind",
            "affect",
            "affect_labels",
            "arousal",
            "crop_pad",
            "crop_square",
            "crop_grow",
            "crop_margin",
        }
        try:
            return cls(
                labels=tuple(_split(need("labels"))),
                categories=cats,
                input_size=(w, h),
                color=need("color").lower(),
                scale=need("scale"),
                scores=need("scores"),
                name=keys.get("name", "model"),
                input=keys.get("input", ""),
                layout=keys.get("layout", "nchw").lower(),
                heads=as_int("heads", 1),
                scores_kind=keys.get("scores_kind", "probabilities").lower(),
                affect=keys.get("affect", ""),
                affect_labels=tuple(_split(keys.get("affect_labels", ""))),
                arousal=keys.get("arousal", "x"),
                crop_pad=as_int("crop_pad", 0),
                crop_square=keys.get("crop_square", "0").lower() in ("1", "true", "yes"),
                crop_grow=as_int("crop_grow", 0),
                crop_margin=as_float("crop_margin"),
                extra={k: v for k, v in keys.items() if k not in known},
            )
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None

    def to_props(self) -> dict[str, str]:
        """The ``ferhal.*`` metadata_props that describe this model."""
        props = {
            "format": FORMAT,
            "name": self.name,
            "labels": ",".join(self.labels),
            "categories": ",".join(c.name.lower() for c in self.categories),
            "input_size": f"{self.input_size[0]}x{self.input_size[1]}",
            "color": self.color,
            "layout": self.layout,
            "scale": self.scale,
            "heads": str(self.heads),
            "scores": self.scores,
            "scores_kind": self.scores_kind,
            "arousal": self.arousal,
            "crop_square": "1" if self.crop_square else "0",
        }
        if self.crop_margin is None:
            props["crop_pad"] = str(self.crop_pad)
            props["crop_grow"] = str(self.crop_grow)
        else:
            props["crop_margin"] = f"{self.crop_margin:g}"
        if self.input:
            props["input"] = self.input
        if self.affect:
            props["affect"] = self.affect
            props["affect_labels"] = ",".join(self.affect_labels)
        props.update(self.extra)
        return {PREFIX + k: v for k, v in props.items()}


def never_outputs(info: ModelInfo) -> list[str]:
    """The ferhal categories (lower case) no label of the model maps to: it can never output them."""
    return [c.name.lower() for c in Expression if c not in info.categories]
