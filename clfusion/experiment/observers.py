"""The loggers a run is observed by: the always-on ones and those chosen with ``--logger``,
checked before any work and registered on the lifecycle hooks for one run only."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from clfusion.core import registry
from clfusion.core.errors import UsageError

#: loggers every ``clfusion bench`` run has, whatever ``--logger`` says
ALWAYS = ("csv",)


def parse(values: list[str]) -> list[str]:
    """``--logger`` values (repeatable, each a comma-separated list) as logger names, the
    always-on ones first, each once."""
    names = [n.strip() for value in values for n in value.split(",") if n.strip()]
    return list(dict.fromkeys([*ALWAYS, *names]))


def resolve(names: list[str]) -> list[type]:
    """The logger classes of ``names``; a missing optional package is one line naming the
    extra that installs it."""
    classes = [registry.lookup("loggers", name) for name in names]
    for cls in classes:
        needs = getattr(cls, "needs", None)
        if needs and importlib.util.find_spec(needs) is None:
            extra = getattr(cls, "extra", None)
            how = f"pip install 'clfusion[{extra}]'" if extra else f"pip install {needs}"
            raise UsageError(f"logger {cls.name!r} needs the {needs} package: {how}")
    return classes


@contextmanager
def observing(classes: list[type]) -> Iterator[list[Any]]:
    """One instance of each logger class registered on the hooks for the block."""
    pm = registry.get_plugin_manager()
    instances = [cls() for cls in classes]
    names = [
        f"clfusion-logger-{cls.name}-{id(obj)}" for cls, obj in zip(classes, instances, strict=True)
    ]
    for obj, name in zip(instances, names, strict=True):
        pm.register(obj, name=name)
    try:
        yield instances
    finally:
        for name in names:
            pm.unregister(name=name)
