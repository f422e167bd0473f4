"""A stand-in for :class:`clfusion.core.bundle.BundleReader` holding one safetensors file's
arrays, for the readers of ``unknown.safetensors`` (``tests/test_unknown_rule.py``,
``tests/test_unknown_scale.py``) without writing a bundle."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class FakeBundle:
    """``arrays(name)`` gives the flattened ``domains`` (and no metadata) whatever ``name``."""

    def __init__(self, domains: dict[str, dict[str, Any]]) -> None:
        from clfusion.core.strategy import flatten_state

        self.path = Path("bundle")
        self.state = flatten_state(domains)

    def arrays(self, name: str) -> tuple[dict[str, Any], dict[str, str]]:
        return self.state, {}
