"""Registration through entry points, exactly as a third-party package registers."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from clfusion import plugins
from clfusion.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fresh_registry(monkeypatch):
    plugins.reset()
    yield monkeypatch
    plugins.reset()


def test_builtins_come_from_entry_points(fresh_registry):
    from importlib.metadata import entry_points

    names = {ep.name for ep in entry_points(group="clfusion.strategies")}
    assert {"exfecam", "fecam"} <= names
    assert {"exfecam", "fecam"} <= set(plugins.strategies())
    assert {"vision", "audio", "features"} <= set(plugins.modalities())
    assert {"av-digits", "folder"} <= set(plugins.benchmarks())


def test_restricting_plugins_by_environment(fresh_registry):
    fresh_registry.setenv(plugins.ENV_RESTRICT, "fecam")
    assert list(plugins.strategies()) == ["fecam"]
    assert plugins.modalities() == {}
    with pytest.raises(UsageError, match="unknown strategy 'exfecam'.*fecam"):
        plugins.lookup("strategies", "exfecam")


def _install_fake_distribution(site: Path) -> None:
    """A real installed distribution (dist-info with entry_points.txt) of a third party."""
    pkg = site / "thirdparty_nearest"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent(
            """
            import numpy as np
            from clfusion.hookspecs import hookimpl
            from clfusion.strategy import Strategy

            class Nearest(Strategy):
                name = "nearest-mean"
                description = "third-party nearest class mean"

                def __init__(self):
                    self.means_ = {}

                def partial_fit(self, X, y, domain):
                    for c in np.unique(y):
                        self.means_[(domain, int(c))] = X[y == c].mean(0)
                    return self

                @property
                def classes_(self):
                    return np.array(sorted({c for _, c in self.means_}))

                def decision_function(self, X, domain):
                    out = np.full((len(X), len(self.classes_)), -np.inf)
                    for j, c in enumerate(self.classes_):
                        if (domain, c) in self.means_:
                            out[:, j] = -((X - self.means_[(domain, c)]) ** 2).sum(1)
                    return out

                def state_arrays(self):
                    return {}

                def load_state_arrays(self, arrays):
                    pass

            @hookimpl
            def clfusion_strategies():
                return [Nearest]
            """
        )
    )
    dist = site / "thirdparty_nearest-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: thirdparty-nearest\nVersion: 0.1\n"
    )
    (dist / "entry_points.txt").write_text(
        "[clfusion.strategies]\nnearest-mean = thirdparty_nearest\n"
    )


def test_third_party_distribution_registers(tmp_path, fresh_registry):
    _install_fake_distribution(tmp_path)
    fresh_registry.syspath_prepend(str(tmp_path))
    assert "nearest-mean" in plugins.strategies()
    out = subprocess.run(
        [sys.executable, "-m", "clfusion.cli", "list"],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(tmp_path), "PATH": ""},
        check=True,
    ).stdout
    assert "nearest-mean" in out and "exfecam" in out and "av-digits" in out


def test_broken_plugin_is_named(tmp_path, fresh_registry):
    from clfusion.errors import ClfusionError

    dist = tmp_path / "broken-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[clfusion.strategies]\nbroken = no_such_module_x\n")
    fresh_registry.syspath_prepend(str(tmp_path))
    with pytest.raises(ClfusionError, match="plugin 'broken'"):
        plugins.strategies()


@pytest.mark.slow
def test_wheel_install_has_every_builtin(tmp_path):
    """``pip install .`` (not editable) gives a working command with all built-ins and the
    vendored default data."""
    wheel_dir = tmp_path / "wheel"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(ROOT),
        ],
        check=True,
    )
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = next((venv / "lib").glob("python*/site-packages"))
    # dependencies from the test environment, but not its editable clfusion
    deps = [p for p in sys.path if p.endswith("site-packages")]
    (site / "deps.pth").write_text("\n".join(deps) + "\n")
    wheel = next(wheel_dir.glob("clfusion-*.whl"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(venv / "bin" / "python"),
            "install",
            "--no-deps",
            "-q",
            str(wheel),
        ],
        check=True,
    )
    out = subprocess.run(
        [str(venv / "bin" / "clfusion"), "list"],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
    ).stdout
    for name in ("exfecam", "fecam", "vision", "audio", "features", "av-digits", "folder"):
        assert name in out
    for name in (
        "fetril",
        "naive-concat",
        "naive-add",
        "joint",
        "radar",
        "ilfr-ablation",
        "noise",
        "tactile",
        "icub-grasp",
    ):
        assert name in out
    assert (
        "site-packages/clfusion_strategies"
        in subprocess.run(
            [
                str(venv / "bin" / "python"),
                "-c",
                "import clfusion_strategies.exfecam as m, clfusion_benchmarks.av_digits as b;"
                "import pathlib; print(m.__file__);"
                "p = pathlib.Path(b.__file__).parent / 'data/av_digits/manifest.csv';"
                "assert p.is_file()",
            ],
            capture_output=True,
            text=True,
            check=True,
            cwd=tmp_path,
        ).stdout
    )
