"""The lifecycle hooks of one experiment, on a plugin manager of its own.

The registry's plugin manager loads the entry points (what is installed); it is not an event
bus. Each :class:`~clfusion.experiment.experiment.Experiment` builds a :class:`Hooks`: a fresh
pluggy manager with the hook specifications, the installed modules that observe every run
(those implementing a lifecycle hook), the run's loggers and, seed by seed, its evaluator.
Everything is validated when it is registered, so a logger's misspelled hook or unknown
argument is one line before any work, never a traceback after it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pluggy

from clfusion.core import hookspecs, registry
from clfusion.core.errors import UsageError

#: the hooks the run loop calls (the rest are registration and report hooks)
LIFECYCLE = (
    "clfusion_after_pretrain",
    "clfusion_before_experience",
    "clfusion_after_training_experience",
    "clfusion_after_predict_batch",
    "clfusion_after_experience",
    "clfusion_after_stream",
    "clfusion_after_run",
)


class Hooks:
    """A plugin manager for one experiment's lifecycle hooks (see the module docstring)."""

    def __init__(self, observers: list[Any] = ()) -> None:
        self.pm = pluggy.PluginManager("clfusion")
        self.pm.add_hookspecs(hookspecs)
        for name, plugin in _installed_observers():
            self.pm.register(plugin, name=name)
        for obj in observers:
            self.add(obj)

    @property
    def hook(self) -> Any:
        return self.pm.hook

    def add(self, obj: Any, name: str | None = None) -> str:
        """Register ``obj`` (a logger, an evaluator) and check it at once: an unknown hook or
        argument is a one-line :class:`UsageError` naming it."""
        name = name or f"{_label(obj)}-{id(obj)}"
        try:
            self.pm.register(obj, name=name)
        except pluggy.PluginValidationError as exc:
            raise UsageError(f"{_label(obj)}: {_one_line(exc)}") from None
        unknown = [c.name for c in self.pm.get_hookcallers(obj) or [] if not c.has_spec()]
        if unknown:
            self.pm.unregister(name=name)
            raise UsageError(
                f"{_label(obj)} implements unknown hook {', '.join(unknown)} (a misspelling? "
                "the hooks are listed in clfusion/core/hookspecs.py)"
            )
        return name

    @contextmanager
    def registered(self, obj: Any) -> Iterator[Any]:
        """``obj`` on the hooks for the duration of the block (one seed's evaluator)."""
        name = self.add(obj)
        try:
            yield obj
        finally:
            self.pm.unregister(name=name)


def _installed_observers() -> list[tuple[str, Any]]:
    """The installed plugins that implement a lifecycle hook: they observe every run."""
    pm = registry.get_plugin_manager()
    return [
        (name, plugin)
        for name, plugin in pm.list_name_plugin()
        if any(c.name in LIFECYCLE for c in pm.get_hookcallers(plugin) or [])
    ]


def _label(obj: Any) -> str:
    """How a message names ``obj``: a logger by its ``name``, anything else by its class."""
    name = getattr(obj, "name", None)
    kind = type(obj).__name__
    return f"logger {name!r} ({kind})" if isinstance(name, str) and name else kind


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
