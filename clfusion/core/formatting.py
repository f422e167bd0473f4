"""How a figure summarised over seeds is written for people: one function, used by every
printer (the bench summary, the comparison table, ``tune``, the report's tables), so the same
``mean ± std`` never reads differently in two places.

The rules:

* ``mean ± std`` with ``digits`` decimals (2 by default: accuracies in percent);
* a count (``count=True``: accepted pseudo-labels, rows) as whole numbers, ``371 ± 0``; the
  ``± std`` is always shown, also when it is 0, so a column of counts lines up and a reader
  sees that the spread was measured (a mean of counts over seeds is rounded to the nearest
  whole number);
* a missing figure (``None``, no ``mean``, or a NaN mean: the fused accuracy of a one-domain
  benchmark) as ``—`` (:data:`MISSING`), never ``nan ± nan``; a finite mean whose std is
  missing or NaN as the mean alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: what a figure that was not measured prints as
MISSING = "—"


def _finite(value: Any) -> bool:
    """A real number that is not NaN or infinite (``None`` and text are not)."""
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def mean_std(
    ms: Mapping[str, Any] | None, *, digits: int = 2, count: bool = False, align: bool = False
) -> str:
    """``ms`` (a ``{"mean", "std"}`` mapping, as results.json holds) as text, by the rules
    of the module docstring. ``align`` pads the mean and the std to fixed widths (for the
    percent figures of a column, up to ``100.00 ± 99.99``), the missing mark to the same width.
    """
    places = 0 if count else digits
    mean_width = places + 4 if places else 4
    std_width = places + 3 if places else 3
    mean = None if ms is None else ms.get("mean")
    if not _finite(mean):
        return MISSING.rjust(mean_width + 3 + std_width) if align else MISSING
    std = ms.get("std") if ms is not None else None
    mean_text = f"{float(mean):.{places}f}"
    if align:
        mean_text = mean_text.rjust(mean_width)
    if not _finite(std):
        return mean_text.ljust(mean_width + 3 + std_width) if align else mean_text
    std_text = f"{float(std):.{places}f}"
    return f"{mean_text} ± {std_text.rjust(std_width) if align else std_text}"
