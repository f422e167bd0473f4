"""The plugin manager and the registries built from it (as pytest's and llm's ``plugins``).

Built-in strategies, modalities and benchmarks are entry points of the clfusion distribution
itself, so a third-party package registers the same way. ``CLFUSION_PLUGINS`` (a comma-separated
list of entry-point names) restricts what loads, which tests use to isolate a plugin.
"""

from __future__ import annotations

import os
from functools import cache, lru_cache
from importlib.metadata import entry_points
from typing import Any

import pluggy

from clfusion import hookspecs
from clfusion.errors import ClfusionError, UsageError

GROUPS = (
    "clfusion.strategies",
    "clfusion.modalities",
    "clfusion.benchmarks",
    "clfusion.reports",
)
ENV_RESTRICT = "CLFUSION_PLUGINS"


@lru_cache(maxsize=1)
def get_plugin_manager() -> pluggy.PluginManager:
    """Create the manager once, add the hook specs and load every entry-point group."""
    pm = pluggy.PluginManager("clfusion")
    pm.add_hookspecs(hookspecs)
    only = os.environ.get(ENV_RESTRICT)
    wanted = None if only is None else {n.strip() for n in only.split(",") if n.strip()}
    for group in GROUPS:
        for ep in entry_points(group=group):
            if wanted is not None and ep.name not in wanted:
                continue
            try:
                pm.load_setuptools_entrypoints(group, name=ep.name)
            except Exception as exc:  # a broken third-party plugin must say which one it is
                raise ClfusionError(
                    f"plugin {ep.name!r} ({group}, {ep.value}) failed to load: {exc}"
                ) from exc
    return pm


def reset() -> None:
    """Forget the loaded plugins and registries (tests that change ``CLFUSION_PLUGINS``)."""
    get_plugin_manager.cache_clear()
    _registry.cache_clear()


@cache
def _registry(kind: str) -> dict[str, Any]:
    hook = getattr(get_plugin_manager().hook, f"clfusion_{kind}")
    found: dict[str, Any] = {}
    for answer in hook():
        for item in answer or []:
            name = item.name
            if name in found:
                raise UsageError(f"two {kind} plugins are both named {name!r}")
            found[name] = item
    return dict(sorted(found.items()))


def strategies() -> dict[str, type]:
    """Registered strategy classes by name."""
    return _registry("strategies")


def modalities() -> dict[str, Any]:
    """Registered modality instances by name."""
    return _registry("modalities")


def benchmarks() -> dict[str, Any]:
    """Registered benchmark instances by name."""
    return _registry("benchmarks")


def lookup(kind: str, name: str) -> Any:
    """One registered item, or a :class:`UsageError` naming what is available."""
    table = _registry(kind)
    if name not in table:
        known = ", ".join(table) or "none"
        singular = {"strategies": "strategy", "modalities": "modality"}.get(kind, kind[:-1])
        raise UsageError(f"unknown {singular} {name!r} (registered: {known})")
    return table[name]


def report_plugins() -> dict[str, str]:
    """Loaded ``clfusion_report_figures`` implementations: plugin name -> module."""
    impls = get_plugin_manager().hook.clfusion_report_figures.get_hookimpls()
    return {i.plugin_name: getattr(i.plugin, "__name__", str(i.plugin)) for i in impls}


def plugin_origin(obj: Any) -> str:
    """Which plugin module provided an item, for ``clfusion list``."""
    module = getattr(obj, "__module__", None) or type(obj).__module__
    return module
