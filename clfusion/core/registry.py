"""The plugin manager and the registries built from it (as pytest's and llm's ``plugins``).

Built-in strategies, modalities, benchmarks, report figures and loggers are entry points of the
clfusion distribution itself, so a third-party package registers the same way. Each entry point
is registered with pluggy as ``"<group>:<distribution>:<entry point>"``
(``clfusion.strategies:clfusion:fecam``): pluggy skips a name it already holds, so a bare entry
point name would let one distribution silently replace another's plugin. Names of strategies,
modalities and benchmarks are checked here, by the host: two plugins offering the same name is
an error naming both distributions.

``CLFUSION_PLUGINS`` (comma-separated selectors) restricts what loads, per group; see
:func:`parse_restriction`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from functools import cache, lru_cache
from importlib.metadata import EntryPoint, distributions
from typing import Any

import pluggy

from clfusion.core import hookspecs
from clfusion.core.errors import ClfusionError, UsageError

#: entry-point groups, in the order ``clfusion list`` shows them
GROUPS = (
    "clfusion.strategies",
    "clfusion.modalities",
    "clfusion.benchmarks",
    "clfusion.reports",
    "clfusion.loggers",
)
ENV_RESTRICT = "CLFUSION_PLUGINS"
#: registries filled by a registration hook, and what one item of each is called
KINDS = {
    "strategies": "strategy",
    "modalities": "modality",
    "benchmarks": "benchmark",
    "loggers": "logger",
}


@dataclass(frozen=True)
class PluginInfo:
    """Where a registered plugin comes from, for messages and ``clfusion list``."""

    name: str  #: its pluggy name, ``<group>:<distribution>:<entry point>``
    group: str | None  #: None for a plugin registered at run time (``pm.register``)
    distribution: str | None
    entry_point: str | None
    module: str
    #: the pluggy name its module is registered under: ``name``, unless another group's entry
    #: point already registered the same module (one module, one plugin, hooks called once)
    registered_as: str

    def describe(self) -> str:
        """``distribution 'x' (pluggy name)``: what a user can act on (uninstall, restrict)."""
        if self.distribution is None:
            return f"plugin {self.name!r} (registered at run time)"
        return f"distribution {self.distribution!r} ({self.name})"


def _short(group: str) -> str:
    return group.removeprefix("clfusion.")


def _group(text: str) -> str:
    """``strategies`` or ``clfusion.strategies`` -> ``clfusion.strategies``."""
    group = text if text.startswith("clfusion.") else f"clfusion.{text}"
    if group not in GROUPS:
        known = ", ".join(_short(g) for g in GROUPS)
        raise UsageError(f"{ENV_RESTRICT}: unknown group {text!r} (groups: {known})")
    return group


def parse_restriction(text: str | None) -> list[tuple[str | None, str | None, str]]:
    """``CLFUSION_PLUGINS`` as ``(group, distribution, entry point)`` selectors.

    Each comma-separated item is ``NAME`` (an entry point of any group: it restricts only the
    groups that have an entry point of that name), ``GROUP:NAME`` or
    ``GROUP:DISTRIBUTION:NAME`` (GROUP as ``strategies`` or ``clfusion.strategies``). A group
    no selector applies to loads in full. Unset or empty: everything loads.
    """
    selectors: list[tuple[str | None, str | None, str]] = []
    for item in (text or "").split(","):
        parts = [p.strip() for p in item.strip().split(":")]
        if parts == [""]:
            continue
        if len(parts) > 3 or not all(parts):
            raise UsageError(
                f"{ENV_RESTRICT}: {item.strip()!r} is not NAME, GROUP:NAME or "
                "GROUP:DISTRIBUTION:NAME"
            )
        if len(parts) == 1:
            selectors.append((None, None, parts[0]))
        elif len(parts) == 2:
            selectors.append((_group(parts[0]), None, parts[1]))
        else:
            selectors.append((_group(parts[0]), parts[1], parts[2]))
    return selectors


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _installed() -> list[tuple[str, EntryPoint]]:
    """``(distribution, entry point)`` of every clfusion group, a distribution found twice on
    ``sys.path`` counted once (the first, as Python would import it)."""
    seen: set[str] = set()
    found = []
    for dist in distributions():
        dist_name = dist.metadata["Name"] or "unknown"
        if _canonical(dist_name) in seen:
            continue
        seen.add(_canonical(dist_name))
        found += [(dist_name, ep) for ep in dist.entry_points if ep.group in GROUPS]
    # built-ins first, so that a clash names the built-in before the newcomer
    return sorted(
        found, key=lambda d: (GROUPS.index(d[1].group), d[0] != "clfusion", d[0], d[1].name)
    )


def _selected(
    installed: list[tuple[str, EntryPoint]], selectors: list[tuple[str | None, str | None, str]]
) -> list[tuple[str, EntryPoint]]:
    """The entry points ``selectors`` let through (all when there are none)."""

    def matches(sel: tuple[str | None, str | None, str], dist: str, ep: EntryPoint) -> bool:
        group, dist_name, name = sel
        return (
            name == ep.name
            and group in (None, ep.group)
            and (dist_name is None or _canonical(dist_name) == _canonical(dist))
        )

    for sel in selectors:
        if not any(matches(sel, dist, ep) for dist, ep in installed):
            shown = ":".join(s for s in (sel[0] and _short(sel[0]), sel[1], sel[2]) if s)
            raise UsageError(f"{ENV_RESTRICT}: no installed plugin matches {shown!r}")
    restricted = {ep.group for sel in selectors for d, ep in installed if matches(sel, d, ep)}
    return [
        (dist, ep)
        for dist, ep in installed
        if ep.group not in restricted or any(matches(sel, dist, ep) for sel in selectors)
    ]


@lru_cache(maxsize=1)
def _load() -> tuple[pluggy.PluginManager, dict[str, PluginInfo]]:
    pm = pluggy.PluginManager("clfusion")
    pm.add_hookspecs(hookspecs)
    infos: dict[str, PluginInfo] = {}
    selectors = parse_restriction(os.environ.get(ENV_RESTRICT))
    for dist, ep in _selected(_installed(), selectors):
        name = f"{ep.group}:{dist}:{ep.name}"
        try:
            plugin = ep.load()
            if not pm.is_registered(plugin):
                pm.register(plugin, name=name)
        except Exception as exc:  # a broken third-party plugin must say which one it is
            raise ClfusionError(
                f"plugin {ep.name!r} of distribution {dist!r} ({ep.group}, {ep.value}) "
                f"failed to load: {_one_line(exc)}"
            ) from exc
        infos[name] = PluginInfo(name, ep.group, dist, ep.name, ep.value, pm.get_name(plugin))
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        name = pm.get_name(exc.plugin) or repr(exc.plugin)
        unknown = [c.name for c in pm.get_hookcallers(exc.plugin) or [] if not c.has_spec()]
        where = infos[name].describe() if name in infos else f"plugin {name!r}"
        raise ClfusionError(
            f"{where} implements unknown hook {', '.join(unknown)} "
            "(a misspelling? the hooks are listed in clfusion/core/hookspecs.py)"
        ) from None
    return pm, infos


def get_plugin_manager() -> pluggy.PluginManager:
    """The manager, created once: hook specs added, every selected entry point loaded."""
    return _load()[0]


def reset() -> None:
    """Forget the loaded plugins and registries (tests that change ``CLFUSION_PLUGINS``)."""
    _load.cache_clear()
    _registry.cache_clear()


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def info(plugin_name: str) -> PluginInfo:
    """Where the plugin registered as ``plugin_name`` comes from (entry point or run time)."""
    pm, infos = _load()
    if plugin_name in infos:
        return infos[plugin_name]
    plugin = pm.get_plugin(plugin_name)
    module = getattr(plugin, "__name__", None) or type(plugin).__module__
    return PluginInfo(plugin_name, None, None, None, module, plugin_name)


def hooks_of(entry: PluginInfo) -> list[str]:
    """The hooks ``entry``'s plugin implements."""
    pm = get_plugin_manager()
    plugin = pm.get_plugin(entry.registered_as)
    return sorted(c.name for c in pm.get_hookcallers(plugin) or [])


def plugin_list() -> list[PluginInfo]:
    """Every plugin loaded from an entry point (in group order), then those registered at run
    time (tests, embedding code)."""
    pm, infos = _load()
    runtime = [info(name) for name, _ in pm.list_name_plugin() if name not in infos]
    return [*infos.values(), *runtime]


@cache
def _registry(kind: str) -> dict[str, tuple[Any, PluginInfo]]:
    """Items of ``kind`` by name, each with the plugin that offered it. Each implementation is
    called on its own so that a duplicate name can be blamed on both distributions."""
    caller = getattr(get_plugin_manager().hook, f"clfusion_{kind}")
    found: dict[str, tuple[Any, PluginInfo]] = {}
    for impl in caller.get_hookimpls():  # in registration order
        if impl.hookwrapper or impl.wrapper:
            continue
        origin = info(impl.plugin_name)
        try:
            answer = list(impl.function() or [])
        except Exception as exc:
            raise ClfusionError(
                f"{origin.describe()}: clfusion_{kind}() failed: {_one_line(exc)}"
            ) from exc
        for item in answer:
            name = getattr(item, "name", None)
            if not isinstance(name, str) or not name:
                raise ClfusionError(
                    f"{origin.describe()}: clfusion_{kind}() returned {item!r}, which has no name"
                )
            if name in found:
                first = found[name][1]
                raise UsageError(
                    f"two plugins offer the {KINDS[kind]} {name!r}: {first.describe()} and "
                    f"{origin.describe()}; uninstall one of them"
                )
            found[name] = (item, origin)
    return dict(sorted(found.items()))


def strategies() -> dict[str, type]:
    """Registered strategy classes by name."""
    return {name: item for name, (item, _) in _registry("strategies").items()}


def modalities() -> dict[str, Any]:
    """Registered modality instances by name."""
    return {name: item for name, (item, _) in _registry("modalities").items()}


def benchmarks() -> dict[str, Any]:
    """Registered benchmark instances by name."""
    return {name: item for name, (item, _) in _registry("benchmarks").items()}


def loggers() -> dict[str, type]:
    """Registered logger classes by name (``--logger``)."""
    return {name: item for name, (item, _) in _registry("loggers").items()}


def origins(kind: str) -> dict[str, PluginInfo]:
    """Which plugin offered each registered item of ``kind``, by item name."""
    return {name: origin for name, (_, origin) in _registry(kind).items()}


def lookup(kind: str, name: str) -> Any:
    """One registered item, or a :class:`UsageError` naming what is available."""
    table = _registry(kind)
    if name not in table:
        known = ", ".join(table) or "none"
        raise UsageError(f"unknown {KINDS[kind]} {name!r} (registered: {known})")
    return table[name][0]


def group_plugins(group: str) -> list[PluginInfo]:
    """The entry points of ``group`` that loaded (``clfusion.reports``, ``clfusion.loggers``)."""
    return [p for p in plugin_list() if p.group == group]
