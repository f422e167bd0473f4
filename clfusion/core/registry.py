"""The plugin manager and the registries built from it (as pytest's and llm's ``plugins``).

Built-in strategies, modalities, benchmarks, report figures, loggers and metrics are entry
points of the clfusion distribution itself, so a third-party package registers the same way.
Each entry point is registered with pluggy as ``"<group>:<distribution>:<entry point>"``
(``clfusion.strategies:clfusion:fecam``): pluggy skips a name it already holds, so a bare entry
point name would let one distribution silently replace another's plugin. Names of strategies,
modalities, benchmarks, loggers and metrics are kept apart here, by the host: every item is
reachable as ``DISTRIBUTION:NAME`` (``mydist:fecam``), and by its bare name when the built-in
offers it or a single plugin does (:func:`_registry`); a clash is a notice, never an error.

``CLFUSION_PLUGINS`` (comma-separated selectors and ``-`` exclusions) restricts what loads, per
group; see :func:`parse_restriction`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from functools import cache, lru_cache
from importlib.metadata import EntryPoint, distributions
from typing import Any, NamedTuple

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
    "clfusion.metrics",
)
ENV_RESTRICT = "CLFUSION_PLUGINS"
#: the distribution whose items keep their bare name whatever else offers that name
BUILTIN = "clfusion"
#: registries filled by a registration hook, and what one item of each is called
KINDS = {
    "strategies": "strategy",
    "modalities": "modality",
    "benchmarks": "benchmark",
    "loggers": "logger",
    "metrics": "metric",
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


class Selector(NamedTuple):
    """One item of ``CLFUSION_PLUGINS``: which entry points it matches, and whether it lets
    them through (a selector) or blocks them (an exclusion, written with a leading ``-``)."""

    group: str | None
    distribution: str | None
    name: str
    exclude: bool = False

    def matches(self, dist: str, ep: EntryPoint) -> bool:
        return (
            self.name == ep.name
            and self.group in (None, ep.group)
            and (self.distribution is None or _canonical(self.distribution) == _canonical(dist))
        )

    def __str__(self) -> str:
        parts = (self.group and _short(self.group), self.distribution, self.name)
        return ("-" if self.exclude else "") + ":".join(p for p in parts if p)


def parse_restriction(text: str | None) -> list[Selector]:
    """``CLFUSION_PLUGINS`` as selectors and exclusions.

    Each comma-separated item is ``NAME`` (an entry point of any group: it restricts only the
    groups that have an entry point of that name), ``GROUP:NAME`` or
    ``GROUP:DISTRIBUTION:NAME`` (GROUP as ``strategies`` or ``clfusion.strategies``). A group
    no selector applies to loads in full. The same forms with a leading ``-`` (``-fecam``,
    ``-strategies:mydist:fecam``) are exclusions: the entry points they match are blocked
    (pluggy's ``set_blocked``, never imported) and everything else loads as the selectors say.
    Unset or empty: everything loads.
    """
    selectors: list[Selector] = []
    for item in (text or "").split(","):
        item = item.strip()
        exclude = item.startswith("-")
        parts = [p.strip() for p in item.removeprefix("-").split(":")]
        if parts == [""] and not exclude:
            continue
        if len(parts) > 3 or not all(parts):
            raise UsageError(
                f"{ENV_RESTRICT}: {item!r} is not NAME, GROUP:NAME or GROUP:DISTRIBUTION:NAME "
                "(each optionally after '-', which excludes it)"
            )
        if len(parts) == 1:
            selectors.append(Selector(None, None, parts[0], exclude))
        elif len(parts) == 2:
            selectors.append(Selector(_group(parts[0]), None, parts[1], exclude))
        else:
            selectors.append(Selector(_group(parts[0]), parts[1], parts[2], exclude))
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
    installed: list[tuple[str, EntryPoint]], selectors: list[Selector]
) -> tuple[list[tuple[str, EntryPoint]], list[tuple[str, EntryPoint]]]:
    """The entry points ``selectors`` let through (all when there are none), and those its
    exclusions block."""
    for sel in selectors:
        if not any(sel.matches(dist, ep) for dist, ep in installed):
            raise UsageError(f"{ENV_RESTRICT}: no installed plugin matches {str(sel)!r}")
    keep = [s for s in selectors if not s.exclude]
    drop = [s for s in selectors if s.exclude]
    restricted = {ep.group for sel in keep for d, ep in installed if sel.matches(d, ep)}
    chosen = [
        (dist, ep)
        for dist, ep in installed
        if ep.group not in restricted or any(sel.matches(dist, ep) for sel in keep)
    ]
    blocked = [(d, ep) for d, ep in installed if any(sel.matches(d, ep) for sel in drop)]
    return [c for c in chosen if c not in blocked], blocked


@lru_cache(maxsize=1)
def _load() -> tuple[pluggy.PluginManager, dict[str, PluginInfo]]:
    pm = pluggy.PluginManager("clfusion")
    pm.add_hookspecs(hookspecs)
    infos: dict[str, PluginInfo] = {}
    selectors = parse_restriction(os.environ.get(ENV_RESTRICT))
    chosen, blocked = _selected(_installed(), selectors)
    for dist, ep in blocked:
        pm.set_blocked(f"{ep.group}:{dist}:{ep.name}")
    for dist, ep in chosen:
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
    runtime = [
        info(name)
        for name, plugin in pm.list_name_plugin()
        if name not in infos and plugin is not None  # None: blocked
    ]
    return [*infos.values(), *runtime]


def blocked() -> list[str]:
    """The pluggy names ``CLFUSION_PLUGINS`` exclusions blocked (never imported)."""
    pm = get_plugin_manager()
    return [name for name, plugin in pm.list_name_plugin() if plugin is None]


@dataclass
class _Table:
    """One registry: every item under its qualified name, and what a bare name means."""

    #: each item once, by the name it is listed and run under: its bare name where it has
    #: one, else its qualified name (``clfusion list``, ``bench --strategy all``)
    items: dict[str, tuple[Any, PluginInfo]] = field(default_factory=dict)
    #: every item by ``DISTRIBUTION:NAME`` (the distribution canonicalised)
    qualified: dict[str, tuple[Any, PluginInfo]] = field(default_factory=dict)
    #: bare names two or more non-built-in plugins offer, with their qualified names
    ambiguous: dict[str, list[str]] = field(default_factory=dict)
    #: one line per clash, for ``clfusion list``
    notes: list[str] = field(default_factory=list)


def _qualifier(origin: PluginInfo) -> str:
    """The ``DISTRIBUTION`` of ``DISTRIBUTION:NAME``: the canonical distribution name (the
    pluggy name of a plugin registered at run time)."""
    return _canonical(origin.distribution or origin.name)


def qualify(name: str) -> str:
    """``MyDist_X:fecam`` -> ``mydist-x:fecam`` (a bare name is returned as it is)."""
    dist, sep, rest = name.partition(":")
    return f"{_canonical(dist)}:{rest}" if sep else name


def _offers(kind: str) -> dict[str, list[tuple[Any, PluginInfo]]]:
    """Every item of ``kind`` by its own name, in registration order (built-ins first). Each
    implementation is called on its own so that an item is known by the plugin offering it."""
    caller = getattr(get_plugin_manager().hook, f"clfusion_{kind}")
    offers: dict[str, list[tuple[Any, PluginInfo]]] = {}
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
            offers.setdefault(name, []).append((item, origin))
    return offers


@cache
def _registry(kind: str) -> _Table:
    """The registry of ``kind``. Every item is kept under ``DISTRIBUTION:NAME``; the bare
    ``NAME`` goes to the built-in (distribution ``clfusion``) where it offers one, else to the
    single plugin offering it; a name two or more other plugins offer has no bare form. A
    distribution offering one name twice keeps the first (and a note says so)."""
    what = KINDS[kind]
    table = _Table()
    for name, offered in sorted(_offers(kind).items()):
        own: list[tuple[str, Any, PluginInfo]] = []
        for item, origin in offered:
            key = f"{_qualifier(origin)}:{name}"
            if key in table.qualified:
                table.notes.append(
                    f"{origin.describe()} offers the {what} {name!r} twice: only the first "
                    f"is used (as {key!r})"
                )
                continue
            table.qualified[key] = (item, origin)
            own.append((key, item, origin))
        builtin = [o for o in own if o[0] == f"{BUILTIN}:{name}"]
        bare = builtin[0] if builtin else own[0] if len(own) == 1 else None
        if bare is None:
            table.ambiguous[name] = [key for key, _, _ in own]
            table.notes.append(
                f"{len(own)} distributions offer the {what} {name!r} "
                f"({', '.join(repr(_qualifier(o)) for _, _, o in own)}): use "
                + " or ".join(repr(key) for key, _, _ in own)
            )
        else:
            table.items[name] = bare[1:]
        for key, item, origin in own:
            if bare is not None and key == bare[0]:
                continue
            if bare is not None:
                table.notes.append(
                    f"distribution {_qualifier(origin)!r} also offers the {what} {name!r}: "
                    f"use {key!r}"
                )
            if not any(item is listed for listed, _ in table.items.values()):
                table.items[key] = (item, origin)  # one object offered twice is listed once
    table.items = dict(sorted(table.items.items()))
    return table


def strategies() -> dict[str, type]:
    """Registered strategy classes by the name they are listed under (each class once)."""
    return {name: item for name, (item, _) in _registry("strategies").items.items()}


def modalities() -> dict[str, Any]:
    """Registered modality instances by the name they are listed under."""
    return {name: item for name, (item, _) in _registry("modalities").items.items()}


def benchmarks() -> dict[str, Any]:
    """Registered benchmark instances by the name they are listed under."""
    return {name: item for name, (item, _) in _registry("benchmarks").items.items()}


def loggers() -> dict[str, type]:
    """Registered logger classes by the name they are listed under (``--logger``)."""
    return {name: item for name, (item, _) in _registry("loggers").items.items()}


def metrics() -> dict[str, type]:
    """Registered metric classes by the name they are listed under: the key of each one's
    value under results.json's ``metrics``."""
    return {name: item for name, (item, _) in _registry("metrics").items.items()}


def origins(kind: str) -> dict[str, PluginInfo]:
    """Which plugin offered each listed item of ``kind``, by the name it is listed under."""
    return {name: origin for name, (_, origin) in _registry(kind).items.items()}


def notes(kind: str) -> list[str]:
    """One line per name clash of ``kind`` (what ``clfusion list`` shows under it)."""
    return list(_registry(kind).notes)


def lookup(kind: str, name: str) -> Any:
    """One registered item by its bare or qualified (``DISTRIBUTION:NAME``) name, or a
    :class:`UsageError` naming what is available (the qualified names, for an ambiguous
    bare name)."""
    table = _registry(kind)
    if name in table.items:
        return table.items[name][0]
    if qualify(name) in table.qualified:
        return table.qualified[qualify(name)][0]
    if name in table.ambiguous:
        choices = " or ".join(repr(key) for key in table.ambiguous[name])
        raise UsageError(f"several plugins offer the {KINDS[kind]} {name!r}: use {choices}")
    known = ", ".join(table.items) or "none"
    raise UsageError(f"unknown {KINDS[kind]} {name!r} (registered: {known})")


def name_of(kind: str, item: Any) -> str:
    """The name ``item`` is listed under (what a result or a saved model records, so that
    :func:`lookup` finds the same item again): its bare name, or ``DISTRIBUTION:NAME`` where
    the bare name belongs to another plugin. An item not registered keeps its ``name``."""
    for name, (listed, _) in _registry(kind).items.items():
        if listed is item:
            return name
    for name, (listed, _) in _registry(kind).qualified.items():
        if listed is item:
            return name
    return item.name


def group_plugins(group: str) -> list[PluginInfo]:
    """The entry points of ``group`` that loaded (``clfusion.reports``, ``clfusion.loggers``)."""
    return [p for p in plugin_list() if p.group == group]


def install_hint(item: Any) -> str | None:
    """How to install what a listed item declares it needs (``needs``: a module; ``extra``:
    the pip extra that installs it), or ``None`` where that module is importable. Found
    without importing it, so listing stays fast and imports no optional package; ``list``
    and ``bench --strategy all`` set such items apart instead of failing on them."""
    from importlib.util import find_spec

    needs = getattr(item, "needs", None)
    if not needs:
        return None
    try:
        if find_spec(needs) is not None:
            return None
    except (ImportError, ValueError):  # a broken or blocked install counts as missing
        pass
    extra = getattr(item, "extra", None)
    return f"pip install 'clfusion[{extra}]'" if extra else f"pip install {needs}"
