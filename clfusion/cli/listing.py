"""``clfusion list``: every installed plugin, where it comes from, and its hooks."""

from __future__ import annotations

from clfusion.core import registry


def cmd_list() -> int:
    """Every plugin: the items of the registries (strategies, modalities, benchmarks,
    metrics), report figures, loggers (those ``--logger`` chooses, then modules observing
    every run), then each plugin's pluggy name (``group:distribution:entry point``, what
    ``CLFUSION_PLUGINS`` takes), module and hooks."""
    for kind in registry.KINDS:
        if kind == "loggers":
            continue
        _print_items(kind)
    _print_group("clfusion.reports")
    _print_items("loggers")
    _print_group("clfusion.loggers", header=False)
    print("plugins (GROUP:DISTRIBUTION:NAME, module, hooks):")
    for entry in registry.plugin_list():
        hooks = ", ".join(registry.hooks_of(entry)) or "no hooks"
        print(f"  {entry.name}  {entry.module}  hooks: {hooks}")
    for name in registry.blocked():
        print(f"  {name}  blocked by {registry.ENV_RESTRICT}")
    return 0


def _print_items(kind: str) -> None:
    """One registry's items with what they are and where they come from (an item whose bare
    name another plugin holds is shown as DISTRIBUTION:NAME), then the items whose package
    is missing, apart, one line per install command, then a note per name clash."""
    table = getattr(registry, kind)()
    origins = registry.origins(kind)
    print(f"{kind}:")
    missing: dict[str, list[str]] = {}
    for name, item in table.items():
        hint = registry.install_hint(item)
        if hint is not None:
            missing.setdefault(hint, []).append(name)
            continue
        print(f"  {name:<16} {item.description}  [{_where(origins[name])}]")
    for hint, names in missing.items():
        print(f"  not installed ({hint}): {', '.join(names)}")
    for note in registry.notes(kind):
        print(f"  note: {note}")


def _print_group(group: str, header: bool = True) -> None:
    """The modules of ``group`` implementing hooks other than a registration hook."""
    entries = [
        e for e in registry.group_plugins(group) if set(registry.hooks_of(e)) - {"clfusion_loggers"}
    ]
    if header:
        print(f"{group.removeprefix('clfusion.')}:")
    for entry in entries:
        hooks = ", ".join(registry.hooks_of(entry))
        print(f"  {entry.entry_point:<16} {hooks}  [{_where(entry)}]")
    if header and not entries:
        print("  (none installed)")


def _where(entry: registry.PluginInfo) -> str:
    """The distribution a plugin comes from, for ``clfusion list``."""
    return entry.distribution or f"registered at run time as {entry.name}"
