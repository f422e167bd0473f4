"""Resolving what an :class:`~clfusion.experiment.experiment.Experiment` runs, once, for the
command line and Python alike: names, classes or objects become the strategy class and its
parameters, the data source, the semi-supervised protocol and the observers; every value out
of range is a one-line :class:`~clfusion.core.errors.UsageError` before any work.
"""

from __future__ import annotations

import importlib.util
import inspect
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from clfusion.core import capabilities, registry
from clfusion.core.errors import UsageError
from clfusion.core.source import Source
from clfusion.core.strategy import Strategy
from clfusion.experiment.ssl import DEFAULT_LABELED, PROTOCOLS, SSLConfig

#: what :func:`default_benchmark` falls back to when no benchmark declares itself the default
NO_DEFAULT = "no benchmark declares itself the default (``default = True``); name one"


def resolve_strategy(spec: Any, params: dict[str, Any] | None) -> tuple[type, dict[str, Any]]:
    """A registered name, a :class:`Strategy` subclass or an instance (its parameters, then
    ``params`` over them) as ``(class, parameters)``; the parameters are checked here."""
    if params is not None and not isinstance(params, Mapping):
        raise UsageError(
            f"params must be a mapping of parameter names to values, got {type(params).__name__}"
        )
    given = dict(params or {})
    if isinstance(spec, str):
        cls = registry.lookup("strategies", spec)
    elif inspect.isclass(spec) and issubclass(spec, Strategy):
        cls = spec
    elif isinstance(spec, Strategy):
        cls, given = type(spec), {**spec.get_params(deep=False), **given}
    else:
        raise UsageError(
            f"strategy must be a registered name, a Strategy class or instance, got {spec!r}"
        )
    cls.from_params(given)  # an unknown or out-of-range parameter fails now, not later
    return cls, given


def strategy_name(cls: type) -> str:
    """What results.json calls the strategy: the name the registry lists it under
    (``DIST:NAME`` where another plugin holds the bare name), else its declared ``name``, else
    its class name (an unregistered class)."""
    return registry.name_of("strategies", cls) or cls.__name__


def default_benchmark() -> str:
    """The registered benchmark that declares itself the default (``default = True``): the
    core names none itself. A third-party default loses to the built-in's."""
    chosen = [name for name, b in registry.benchmarks().items() if getattr(b, "default", False)]
    origins = registry.origins("benchmarks")
    chosen.sort(key=lambda n: origins[n].distribution != "clfusion")
    if not chosen:
        raise UsageError(NO_DEFAULT)
    return chosen[0]


def resolve_source(
    benchmark: Any, data: str | Path | None, built: Source | None = None
) -> tuple[str, Source]:
    """``benchmark`` (a registered name, a :class:`Source`, or ``None``) and ``data`` (a
    folder or ``.npz``) as ``(benchmark name, source)``, checked before anything is read.
    ``built``: the source these already gave (several runs of one bench share one build)."""
    if isinstance(benchmark, Source):
        if data is not None:
            raise UsageError("data cannot be given with a Source: the source already holds it")
        return benchmark.name, benchmark
    if benchmark is not None and not isinstance(benchmark, str):
        raise UsageError(f"benchmark must be a registered name or a Source, got {benchmark!r}")
    data = as_path("data", data)
    if data is not None and not data.exists():
        raise UsageError(f"data not found: {data}")
    name = benchmark or ("folder" if data is not None else default_benchmark())
    bench = registry.lookup("benchmarks", name)
    if capabilities.has(bench, "needs_data") and data is None:
        raise UsageError(f"benchmark {name!r} needs --data DIR")
    if built is not None:
        return name, built
    return name, bench.build(Path(data) if data is not None else None)


def as_path(what: str, value: Any) -> Path | None:
    """``value`` as a path (``None`` stays ``None``): a number or a list there is one
    ``UsageError`` naming the argument, not ``pathlib``'s ``TypeError``."""
    if value is None:
        return None
    if not isinstance(value, (str, os.PathLike)):
        raise UsageError(f"{what} must be a path (str or pathlib.Path), got {type(value).__name__}")
    return Path(value)


def resolve_ssl(ssl: Any) -> SSLConfig:
    """``None``/``"none"``, a protocol name (``random``, ``unseen``: 70% labeled, every
    domain) or an :class:`SSLConfig` as it is."""
    if isinstance(ssl, SSLConfig):
        return ssl
    if ssl is None or (isinstance(ssl, str) and ssl in PROTOCOLS):
        return SSLConfig(ssl or "none", DEFAULT_LABELED, None, "pool")
    raise UsageError(f"ssl must be one of {', '.join(PROTOCOLS)} or an SSLConfig, got {ssl!r}")


def check_counts(**counts: int | None) -> None:
    """Each count (``seeds``, ``experiences``, ``batch_size``...) an integer of at least 1;
    ``None`` is allowed and means the default."""
    for name, value in counts.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            flag = name.replace("_", "-")
            raise UsageError(f"--{flag} must be an integer of at least 1, got {value!r}")


def resolve_loggers(loggers: Any) -> list[Any]:
    """Logger names (``--logger``, comma-separated allowed), classes or objects as objects; a
    missing optional package is one line naming the extra that installs it."""
    items = [loggers] if isinstance(loggers, str) else list(loggers or [])
    out = []
    for item in items:
        if isinstance(item, str):
            out += [_logger_class(n.strip())() for n in item.split(",") if n.strip()]
        elif inspect.isclass(item):
            out.append(item())
        else:
            out.append(item)
    return out


def _logger_class(name: str) -> type:
    cls = registry.lookup("loggers", name)
    needs = getattr(cls, "needs", None)
    if needs and importlib.util.find_spec(needs) is None:
        extra = getattr(cls, "extra", None)
        how = f"pip install 'clfusion[{extra}]'" if extra else f"pip install {needs}"
        raise UsageError(f"logger {cls.name!r} needs the {needs} package: {how}")
    return cls


def resolve_metrics(extra: Any = ()) -> dict[str, type]:
    """The metric plugins a run measures, by the name results.json keeps each under: every
    installed one (``clfusion list``), then the classes of ``extra`` (a
    :class:`~clfusion.experiment.evaluation.Metric` subclass each, by its ``name``, which no
    installed metric may hold)."""
    from clfusion.experiment.evaluation import Metric

    chosen = dict(registry.metrics())
    for cls in [extra] if inspect.isclass(extra) else list(extra or []):
        if not (inspect.isclass(cls) and issubclass(cls, Metric)):
            raise UsageError(f"metrics: expected Metric subclasses, got {cls!r}")
        if not isinstance(cls.name, str) or not cls.name:
            raise UsageError(f"metrics: {cls.__name__} has no name")
        if cls.name in chosen and chosen[cls.name] is not cls:
            raise UsageError(
                f"metrics: {cls.__name__} is named {cls.name!r}, as an installed metric "
                "(clfusion list); give it another name"
            )
        chosen[cls.name] = cls
    return chosen
