"""Pixel scaling written as data (``x/255``, ``(x/255-0.5)*2``) and read as an affine map, never eval'd."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ferhal.errors import ModelError

_TOKEN = re.compile(r"\s*(?:(\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|(x)|([-+*/()]))")


@dataclass(frozen=True)
class Affine:
    """``y = a * x + b``: what every supported scaling formula reduces to."""

    a: float
    b: float

    def __call__(self, x):  # noqa: ANN001, ANN204 - numpy or float in, same out
        return x * self.a + self.b if self.b else x * self.a


class _Parser:
    """Recursive-descent reader of + - * / ( ) numbers and x, keeping each value affine in x."""

    def __init__(self, text: str, field: str) -> None:
        self.text = text
        self.field = field
        self.tokens = self._lex(text)
        self.pos = 0

    def _fail(self, rule: str) -> ModelError:
        return ModelError(f"{self.field}={self.text!r}: {rule}")

    def _lex(self, text: str) -> list[str]:
        out: list[str] = []
        i = 0
        while i < len(text):
            if text[i:].strip() == "":
                break
            m = _TOKEN.match(text, i)
            if not m:
                raise self._fail(
                    f"unexpected character {text[i:].strip()[0]!r}; allowed: numbers, x, + - * / ( )"
                )
            out.append(m.group(m.lastindex or 0))
            i = m.end()
        return out

    def _peek(self) -> str | None:
        return self.tokens[self.pos] if self.pos < len(self.tokens) else None

    def _take(self) -> str:
        tok = self._peek()
        if tok is None:
            raise self._fail("formula ends too early")
        self.pos += 1
        return tok

    def parse(self) -> Affine:
        a, b = self._expr()
        if self._peek() is not None:
            raise self._fail(f"unexpected {self._peek()!r}")
        if a == 0:
            raise self._fail("the formula does not depend on x")
        return Affine(a, b)

    def _expr(self) -> tuple[float, float]:
        a, b = self._term()
        while self._peek() in ("+", "-"):
            op = self._take()
            c, d = self._term()
            a, b = (a + c, b + d) if op == "+" else (a - c, b - d)
        return a, b

    def _term(self) -> tuple[float, float]:
        a, b = self._unary()
        while self._peek() in ("*", "/"):
            op = self._take()
            c, d = self._unary()
            if op == "*":
                if a and c:
                    raise self._fail("x*x is not affine")
                a, b = a * d + c * b, b * d
            else:
                if c:
                    raise self._fail("division by an expression in x is not affine")
                if d == 0:
                    raise self._fail("division by zero")
                a, b = a / d, b / d
        return a, b

    def _unary(self) -> tuple[float, float]:
        if self._peek() == "-":
            self._take()
            a, b = self._unary()
            return -a, -b
        if self._peek() == "+":
            self._take()
            return self._unary()
        tok = self._take()
        if tok == "x":
            return 1.0, 0.0
        if tok == "(":
            val = self._expr()
            if self._take() != ")":
                raise self._fail("missing ')'")
            return val
        if tok in "+-*/)":
            raise self._fail(f"unexpected {tok!r}")
        return 0.0, float(tok)


def parse_affine(text: str, field: str = "scale") -> Affine:
    """Read a scaling formula in x into ``a*x+b``; ModelError naming ``field`` if it is not affine."""
    if not isinstance(text, str) or not text.strip():
        raise ModelError(f"{field}={text!r}: must be a formula in x such as 'x/255'")
    return _Parser(text, field).parse()
