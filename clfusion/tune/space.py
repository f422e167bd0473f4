"""The search space of ``clfusion tune --param`` (the forms are in :mod:`clfusion.tune.study`'s
docstring) and the corners every strategy is checked at before a trial runs."""

from __future__ import annotations

import json
from typing import Any

from clfusion.core.errors import UsageError


def _json_or_text(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _number(text: str) -> int | float | None:
    value = _json_or_text(text.strip())
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return value


def parse_space(items: list[str]) -> tuple[dict[str, dict], dict[str, Any]]:
    """Split ``--param`` texts into a search space (name -> spec) and fixed parameters."""
    space: dict[str, dict] = {}
    fixed: dict[str, Any] = {}
    for text in items:
        if "=" not in text:
            raise UsageError(f"--param takes name=low:high, name=a|b|c or name=value, got {text!r}")
        name, value = (part.strip() for part in text.split("=", 1))
        if not name:
            raise UsageError(f"--param {text!r} has no parameter name")
        if name in space or name in fixed:
            raise UsageError(f"--param {name} is given twice")
        parts = value.split(":")
        if "|" in value:
            choices = [_json_or_text(c.strip()) for c in value.split("|")]
            if len(set(map(json.dumps, choices))) != len(choices):
                raise UsageError(f"--param {name}: repeated choice in {value!r}")
            space[name] = {"type": "categorical", "choices": choices}
        elif len(parts) in (2, 3) and all(_number(p) is not None for p in parts[:2]):
            low, high = _number(parts[0]), _number(parts[1])
            log = len(parts) == 3
            if log and parts[2].strip() != "log":
                raise UsageError(f"--param {name}: the third part of a range can only be 'log'")
            if not low < high:
                raise UsageError(f"--param {name}: the range needs low < high, got {value!r}")
            if log and low <= 0:
                raise UsageError(f"--param {name}: a log range needs bounds > 0, got {value!r}")
            kind = "int" if isinstance(low, int) and isinstance(high, int) else "float"
            space[name] = {"type": kind, "low": low, "high": high, "log": log}
        else:
            fixed[name] = _json_or_text(value)
    if not space:
        raise UsageError("nothing to tune: give at least one --param name=low:high or name=a|b")
    return space, fixed


def distributions(space: dict[str, dict]) -> dict[str, Any]:
    """The Optuna distributions of a parsed search space."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    out: dict[str, Any] = {}
    for name, spec in space.items():
        if spec["type"] == "categorical":
            out[name] = CategoricalDistribution(spec["choices"])
        elif spec["type"] == "int":
            out[name] = IntDistribution(spec["low"], spec["high"], log=spec["log"])
        else:
            out[name] = FloatDistribution(spec["low"], spec["high"], log=spec["log"])
    return out


def corner_params(space: dict[str, dict], fixed: dict[str, Any]) -> list[dict[str, Any]]:
    """Parameter sets at the edges of the space (every bound, every choice), to reject a
    space the strategy cannot take before any trial runs."""
    base = dict(fixed)
    for name, spec in space.items():
        base[name] = spec["choices"][0] if spec["type"] == "categorical" else spec["low"]
    out = [base]
    for name, spec in space.items():
        values = spec["choices"] if spec["type"] == "categorical" else [spec["high"]]
        out += [{**base, name: v} for v in values]
    return out


def layer_values(space: dict[str, dict], fixed: dict[str, Any], strategy_cls: type) -> set[int]:
    """Every intra-layer depth a trial may ask for, so features are extracted once for all."""
    layers = set()
    for params in corner_params(space, fixed):
        layers.add(int(strategy_cls.from_params(params).layers))
    spec = space.get("layers")
    if spec and spec["type"] == "int":
        layers |= set(range(int(spec["low"]), int(spec["high"]) + 1))
    return layers
