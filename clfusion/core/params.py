"""Declared parameter constraints (scikit-learn's ``_parameter_constraints``, kept small).

A strategy declares once, in its class, what each ``__init__`` parameter accepts::

    parameter_constraints = {"layers": Interval(int, 1, None), "mode": Options(MODES)}

and :class:`~clfusion.core.strategy.Strategy` checks every construction against it in one place,
before ``__init__`` runs, with a one-line ``UsageError`` naming the strategy, the parameter,
what it accepts and what it got.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real
from typing import Any, Protocol


class Constraint(Protocol):
    def accepts(self, value: Any) -> bool:
        """Whether ``value`` is allowed."""

    def phrase(self) -> str:
        """What the error message says after the parameter's name ("must be ...")."""


@dataclass(frozen=True)
class Interval:
    """A number of ``kind`` (``int``, or ``Real`` for any int or float; never a bool) between
    ``low`` and ``high`` (``None``: unbounded), both ends included unless ``closed`` says
    ``"left"``, ``"right"`` or ``"neither"``; ``none`` also allows ``None``. ``doc`` replaces
    the generated phrase ("is a cosine similarity in [-1, 1]")."""

    kind: type
    low: float | None = None
    high: float | None = None
    closed: str = "both"
    none: bool = False
    doc: str = ""

    def accepts(self, value: Any) -> bool:
        if value is None:
            return self.none
        if isinstance(value, bool) or not isinstance(value, self.kind):
            return False
        if self.low is not None and (
            value < self.low or (value == self.low and self.closed in ("right", "neither"))
        ):
            return False
        return self.high is None or not (
            value > self.high or (value == self.high and self.closed in ("left", "neither"))
        )

    def phrase(self) -> str:
        if self.doc:
            return self.doc
        what = "an integer" if self.kind is int else "a number"
        left = self.closed in ("both", "left")
        right = self.closed in ("both", "right")
        if self.low == 0 and not left and self.high is None:
            what = "a positive " + ("integer" if self.kind is int else "number")
        elif self.low is not None and self.high is not None:
            what += f" in {'[' if left else '('}{self.low}, {self.high}{']' if right else ')'}"
        elif self.low is not None:
            what += f" {'>=' if left else '>'} {self.low}"
        elif self.high is not None:
            what += f" {'<=' if right else '<'} {self.high}"
        return f"must be {what}" + (" or None" if self.none else "")


@dataclass(frozen=True)
class Options:
    """One of a fixed set of values."""

    values: tuple[Any, ...]

    def accepts(self, value: Any) -> bool:
        return any(type(value) is type(v) and value == v for v in self.values)

    def phrase(self) -> str:
        return f"must be one of {', '.join(str(v) for v in self.values)}"


#: the parameters most strategies share
POSITIVE_INT = Interval(int, 1, None)
LAYERS = POSITIVE_INT
SEED = Interval(int)
OPTIONAL_SEED = Interval(int, none=True)
POSITIVE = Interval(Real, 0, None, closed="neither")
NON_NEGATIVE = Interval(Real, 0, None)
