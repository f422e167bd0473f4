"""Fake third-party distributions: real ``dist-info`` folders (METADATA, entry_points.txt) and
their modules, written into a folder that a test puts on ``sys.path``."""

from __future__ import annotations

import textwrap
from pathlib import Path


def install_distribution(
    site: Path, name: str, modules: dict[str, str], entry_points: dict[str, dict[str, str]]
) -> None:
    """Write distribution ``name`` into ``site``: ``modules`` maps a dotted module name to its
    source (dedented), ``entry_points`` maps a group to ``{entry point name: module}``."""
    for module, source in modules.items():
        parts = module.split(".")
        folder = site.joinpath(*parts[:-1])
        folder.mkdir(parents=True, exist_ok=True)
        for i in range(1, len(parts)):  # packages above the module
            init = site.joinpath(*parts[:i], "__init__.py")
            if not init.exists():
                init.write_text("")
        (folder / f"{parts[-1]}.py").write_text(textwrap.dedent(source))
    dist = site / f"{name.replace('-', '_')}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{ep} = {value}" for ep, value in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")


#: a minimal strategy module: ``strategy_module("x")`` offers a strategy named ``x``
STRATEGY = """
import numpy as np
from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class Nearest(Strategy):
    name = {name!r}
    description = "third-party nearest class mean"

    def __init__(self):
        self.means_ = {{}}

    def partial_fit(self, X, y, domain):
        for c in np.unique(y):
            self.means_[(domain, int(c))] = X[y == c].mean(0)
        return self

    @property
    def classes_(self):
        return np.array(sorted({{c for _, c in self.means_}}))

    def decision_function(self, X, domain):
        out = np.full((len(X), len(self.classes_)), -np.inf)
        for j, c in enumerate(self.classes_):
            if (domain, c) in self.means_:
                out[:, j] = -((X - self.means_[(domain, c)]) ** 2).sum(1)
        return out

    def state_arrays(self):
        return {{}}

    def load_state_arrays(self, arrays):
        pass


@hookimpl
def clfusion_strategies():
    return [Nearest]
"""


def strategy_module(name: str) -> str:
    return STRATEGY.format(name=name)
