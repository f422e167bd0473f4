"""results.json as strict JSON with a versioned, shipped schema.

A run's results are read by other tools (``jq``, JavaScript, databases) whose JSON parsers
reject ``NaN`` and ``Infinity``, so every non-finite number is written as ``null`` and the
file is written with ``allow_nan=False``: a value that slipped through is an error here, not a
file another tool cannot read. ``schema_version`` names the shape; the JSON Schema
(``clfusion/experiment/schemas/results.schema.json``, shipped as package data) declares it, and
:func:`validate` checks a file or a dict against it, for users as for the test suite. The
schemas of earlier versions ship too (:data:`SCHEMA_FILES`), so a file written by an older
clfusion is still checked against the shape it was written in.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.errors import DataError
from clfusion.core.files import atomic_write

#: 4: seeds that draw their own extractors (``extractor_draws``; per seed its extractors'
#: digests; ``provenance``'s extractor digests and cache keys a list per seed where they
#: differ); 3: what was measured (``provenance``'s extractor and data digests and decoder versions,
#: ``test_rows``) and per seed which test rows were right (``correct``, what the comparison's
#: bootstrap draws); 2: the metric plugins' values (``metrics``, per seed and over seeds);
#: 1: before them
SCHEMA_VERSION = 4
SCHEMA_FILE = "results.schema.json"
#: the shipped schema of every version :func:`validate` knows
SCHEMA_FILES = {
    1: "results.v1.schema.json",
    2: "results.v2.schema.json",
    3: "results.v3.schema.json",
    SCHEMA_VERSION: SCHEMA_FILE,
}


def strict(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes with ``allow_nan=False``: NaN and
    infinities become ``None``, numpy scalars and arrays plain Python values, tuples lists."""
    if isinstance(obj, dict):
        return {str(k): strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, np.generic):
        return strict(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(result: dict[str, Any]) -> str:
    """The text of results.json: strict JSON, ``schema_version`` first."""
    body = strict(result)
    body.pop("schema_version", None)
    return json.dumps({"schema_version": SCHEMA_VERSION, **body}, indent=2, allow_nan=False)


def write(path: str | Path, result: dict[str, Any]) -> Path:
    """Write ``result`` as results.json at ``path`` atomically (never half a file)."""
    return atomic_write(path, dumps(result))


@cache
def schema(version: int = SCHEMA_VERSION) -> dict[str, Any]:
    """The shipped JSON Schema of results.json of ``version`` (the current one by default)."""
    name = SCHEMA_FILES[version]
    text = resources.files("clfusion.experiment.schemas").joinpath(name).read_text("utf-8")
    return json.loads(text)


def validate(source: str | Path | dict[str, Any]) -> dict[str, Any]:
    """Check a results.json (a path or the loaded dict) against the schema; return the dict.

    The schema is the one of the file's ``schema_version`` (an older file fits its own
    version's shape); a version this clfusion does not know is checked against the current
    one. Raises a one-line :class:`~clfusion.core.errors.DataError` naming the first offending
    value (its JSON path) for a file that is not strict JSON or does not fit the schema."""
    import jsonschema

    where = "results" if isinstance(source, dict) else str(source)
    data = source if isinstance(source, dict) else _load_strict(Path(source))
    given = data.get("schema_version") if isinstance(data, dict) else None
    version = given if isinstance(given, int) and given in SCHEMA_FILES else SCHEMA_VERSION
    validator = jsonschema.Draft202012Validator(schema(version))
    error = jsonschema.exceptions.best_match(validator.iter_errors(data))
    if error is not None:
        message = " ".join(error.message.split())
        message = message if len(message) <= 200 else message[:197] + "..."
        raise DataError(f"{where}: {error.json_path}: {message} (results schema {version})")
    return data


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not strict JSON")


def _load_strict(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
        return json.loads(text, parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"{path}: not a strict JSON results file ({exc})") from None


class Results:
    """What :meth:`clfusion.Experiment.run` returns: results.json's content (``data``, the
    same dict :func:`write` writes) with its headline figures as attributes, and the last
    seed's learned strategy (``strategy``: to save or to keep predicting with)."""

    def __init__(self, data: dict[str, Any], strategy: Any = None) -> None:
        self.data = data
        self.strategy = strategy

    def __getitem__(self, key: str) -> Any:
        return self.data[key]

    def __repr__(self) -> str:
        what = f"{self.data['strategy']} on {self.data['benchmark']}"
        return f"<Results {what}: A_D {self.A_D['mean']:.2f}>"

    @property
    def A_D(self) -> dict[str, float]:  # noqa: N802 (the paper's name)
        """Mean and std over seeds of A_D (percent)."""
        return self.data["A_D"]

    @property
    def A_T(self) -> dict[str, dict[str, float]]:  # noqa: N802
        """Per domain, mean and std over seeds of A_T."""
        return self.data["A_T"]

    @property
    def a_t(self) -> dict[str, list[list[float]]]:
        """Per domain, per seed, a_t after each of the domain's experiences."""
        return self.data["a_t"]

    @property
    def per_seed(self) -> list[dict[str, Any]]:
        return self.data["per_seed"]

    @property
    def metrics(self) -> dict[str, Any]:
        """Every metric plugin's value over seeds, by name (``bwt``, ``fwt``, ``per_class``,
        ``confusion`` and any third party's); ``{}`` for a file of schema version 1."""
        return self.data.get("metrics", {})

    @property
    def matrix(self) -> list[list[list[float]]]:
        """Per seed, the accuracy matrix R[i][j] (NaN above the diagonal)."""
        return [r["matrix"] for r in self.per_seed]

    def write(self, path: str | Path) -> Path:
        """results.json at ``path``, strict and atomic."""
        return write(path, self.data)
