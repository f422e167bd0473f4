"""``--config FILE``: a command's options from a YAML or JSON mapping, and the resolved
options each run writes beside its results (``config.json``), so that
``clfusion bench --config runs/x/config.json`` repeats run ``x``.

Keys are the options' long names with ``-`` or ``_`` (``batch-size``, ``batch_size``); a flag
given on the command line wins over the file. ``param`` is a mapping of strategy parameters,
``noise`` a list of ``DOMAIN=SIGMA``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from clfusion.core.errors import UsageError

#: options never read from or written to a config: where a run goes is the new run's choice
NOT_CONFIG = {"help", "config", "out", "force", "resume", "command"}


def read(path: Path) -> dict[str, Any]:
    """The mapping in ``path`` (``.yaml``/``.yml`` as YAML, anything else as JSON)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"--config {path}: cannot read it ({exc.strerror})") from None
    except UnicodeDecodeError as exc:  # found by the CLI fuzz: a traceback before
        raise UsageError(
            f"--config {path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at {exc.start})"
        ) from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # yaml.YAMLError, json.JSONDecodeError
        first = " ".join(str(exc).split())
        raise UsageError(f"--config {path}: not valid {path.suffix or 'JSON'}: {first}") from None
    if not isinstance(data, dict):
        raise UsageError(f"--config {path}: must hold a mapping of option names to values")
    return data


def _actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in parser._actions if a.dest not in NOT_CONFIG}


def _typed(value: Any, action: argparse.Action) -> Any:
    """``value`` as the option's flag would give it, or ``None`` where it cannot be."""
    kind = action.type
    if value is None:
        return None
    if isinstance(action, argparse._AppendAction) and action.type is None:  # --logger
        items = [value] if isinstance(value, str) else value
        ok = isinstance(items, list) and all(isinstance(v, str) for v in items)
        return list(items) if ok else None
    if action.nargs == 0:  # store_true
        return value if isinstance(value, bool) else None
    if isinstance(value, bool):
        return None
    if isinstance(value, str) and kind is not None:
        try:
            return kind(value)
        except (ValueError, TypeError, UsageError):
            return None
    if kind is float and isinstance(value, (int, float)):
        return float(value)
    if kind is int and isinstance(value, int):
        return value
    return value if kind is None and isinstance(value, str) else None


def defaults(path: Path, parser: argparse.ArgumentParser, converters: dict[str, Any]) -> dict:
    """The file's options as ``parser`` defaults (``set_defaults``), each checked: an unknown
    key or a value the option refuses is one line. ``converters`` turns ``param``/``noise``
    into what their ``type`` gives."""
    actions = _actions(parser)
    found = {}
    for key, value in read(path).items():
        dest = str(key).replace("-", "_")
        if dest not in actions:
            known = ", ".join(sorted(d.replace("_", "-") for d in actions))
            raise UsageError(f"--config {path}: unknown option {key!r} (options: {known})")
        action = actions[dest]
        value = converters[dest](value) if dest in converters else _typed(value, action)
        if value is None and action.default is not None:
            raise UsageError(f"--config {path}: {key}: {read(path)[key]!r} is not a valid value")
        if action.choices is not None and value not in (*action.choices, action.default):
            raise UsageError(
                f"--config {path}: {key} must be one of {', '.join(map(str, action.choices))}, "
                f"got {value!r}"
            )
        found[dest] = value
    return found


def resolved(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """Every option of ``parser`` as ``args`` holds it, JSON-ready (paths absolute,
    ``param`` a mapping, ``noise`` ``DOMAIN=SIGMA`` strings)."""
    out: dict[str, Any] = {}
    for dest in _actions(parser):
        value = getattr(args, dest)
        if isinstance(value, Path):
            value = str(value.resolve())
        elif dest == "param":
            value = dict(value)
        elif dest == "noise":
            value = [f"{name}={sigma}" for name, sigma in value]
        out[dest.replace("_", "-")] = value
    return out
