"""Registration through entry points, exactly as a third-party package registers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fakedist import install_distribution, strategy_module

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import ClfusionError, UsageError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fresh_registry(monkeypatch):
    registry.reset()
    yield monkeypatch
    registry.reset()


def test_builtins_come_from_entry_points(fresh_registry):
    from importlib.metadata import entry_points

    names = {ep.name for ep in entry_points(group="clfusion.strategies")}
    assert {"exfecam", "fecam"} <= names
    assert {"exfecam", "fecam"} <= set(registry.strategies())
    assert {"vision", "audio", "features"} <= set(registry.modalities())
    assert {"av-digits", "folder"} <= set(registry.benchmarks())


def test_restricting_plugins_by_environment(fresh_registry):
    """A bare name restricts only the groups that have it: modalities still load."""
    fresh_registry.setenv(registry.ENV_RESTRICT, "fecam")
    assert list(registry.strategies()) == ["fecam"]
    assert {"vision", "audio", "features"} <= set(registry.modalities())
    assert {"av-digits", "folder"} <= set(registry.benchmarks())
    with pytest.raises(UsageError, match="unknown strategy 'exfecam'.*fecam"):
        registry.lookup("strategies", "exfecam")


@pytest.mark.parametrize(
    "value",
    [
        "ncm,folder",
        "strategies:ncm,benchmarks:folder",
        "clfusion.strategies:thirdparty-ncm:ncm,clfusion.benchmarks:clfusion:folder",
    ],
)
def test_restriction_works_per_group(tmp_path, fresh_registry, value):
    install_distribution(
        tmp_path,
        "thirdparty-ncm",
        {"tp_ncm": strategy_module("ncm")},
        {"clfusion.strategies": {"ncm": "tp_ncm"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    fresh_registry.setenv(registry.ENV_RESTRICT, value)
    assert list(registry.strategies()) == ["ncm"]
    assert list(registry.benchmarks()) == ["folder"]
    assert "features" in registry.modalities()  # what `--data x.npz` needs
    reports = [p.entry_point for p in registry.group_plugins("clfusion.reports")]
    assert {"radar", "noise"} <= set(reports)


@pytest.mark.parametrize(
    "value, message",
    [
        ("no-such-plugin", "no installed plugin matches 'no-such-plugin'"),
        ("strategies:folder", "no installed plugin matches 'strategies:folder'"),
        ("widgets:fecam", "unknown group 'widgets'"),
        ("a:b:c:d", "is not NAME, GROUP:NAME or GROUP:DISTRIBUTION:NAME"),
    ],
)
def test_bad_restriction_is_one_line(fresh_registry, capsys, value, message):
    fresh_registry.setenv(registry.ENV_RESTRICT, value)
    assert main(["list"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_third_party_distribution_registers(tmp_path, fresh_registry):
    install_distribution(
        tmp_path,
        "thirdparty-nearest",
        {"thirdparty_nearest": strategy_module("nearest-mean")},
        {"clfusion.strategies": {"nearest-mean": "thirdparty_nearest"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    assert "nearest-mean" in registry.strategies()
    assert registry.origins("strategies")["nearest-mean"].distribution == "thirdparty-nearest"
    out = subprocess.run(
        [sys.executable, "-m", "clfusion.cli", "list"],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(tmp_path), "PATH": ""},
        check=True,
    ).stdout
    assert "nearest-mean" in out and "exfecam" in out and "av-digits" in out
    assert "clfusion.strategies:thirdparty-nearest:nearest-mean  thirdparty_nearest" in out


FIGURE = """
from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import save_figure
from matplotlib.figure import Figure


@hookimpl
def clfusion_report_figures(runs, out):
    fig = Figure()
    fig.add_subplot(1, 1, 1).plot([r["A_D"]["mean"] for r in runs])
    return [save_figure(fig, out / "{png}")]
"""


def test_entry_points_named_like_builtins_add_and_never_replace(tmp_path, fresh_registry):
    """A third party's `fecam`, `radar` and `noise` entry points sit beside the built-ins."""
    install_distribution(
        tmp_path,
        "thirdparty-clash",
        {
            "tp_clash.nearest": strategy_module("nearest-mean"),
            "tp_clash.radar": FIGURE.format(png="tp-radar.png"),
            "tp_clash.noise": FIGURE.format(png="tp-noise.png"),
        },
        {
            "clfusion.strategies": {"fecam": "tp_clash.nearest"},
            "clfusion.reports": {"radar": "tp_clash.radar", "noise": "tp_clash.noise"},
        },
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    assert {"fecam", "exfecam", "nearest-mean"} <= set(registry.strategies())
    origins = registry.origins("strategies")
    assert origins["fecam"].distribution == "clfusion"
    assert origins["nearest-mean"].name == "clfusion.strategies:thirdparty-clash:fecam"
    reports = {(p.distribution, p.entry_point) for p in registry.group_plugins("clfusion.reports")}
    for name in ("radar", "noise"):
        assert {("clfusion", name), ("thirdparty-clash", name)} <= reports
    code = main(["report", str(_results(tmp_path / "run")), "--out", str(tmp_path / "r")])
    assert code == 0
    written = {p.name for p in (tmp_path / "r").iterdir()}
    assert {"tp-radar.png", "tp-noise.png", "matrix-fetril.png", "radar-b.png"} <= written


MISSPELLED = """
from clfusion.core.hookspecs import hookimpl


@hookimpl
def clfusion_after_experiance(run, experience, metrics):
    pass
"""


def test_misspelled_hook_is_an_error_naming_plugin_and_hook(tmp_path, fresh_registry, capsys):
    install_distribution(
        tmp_path,
        "thirdparty-typo",
        {"tp_typo": MISSPELLED},
        {"clfusion.loggers": {"typo": "tp_typo"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    with pytest.raises(ClfusionError, match="unknown hook clfusion_after_experiance") as info:
        registry.get_plugin_manager()
    assert "clfusion.loggers:thirdparty-typo:typo" in str(info.value)
    assert main(["list"]) == 1
    err = capsys.readouterr().err
    assert "clfusion_after_experiance" in err and "thirdparty-typo" in err
    assert len(err.strip().splitlines()) == 1


def test_list_shows_every_plugin_with_distribution_and_hooks(tmp_path, fresh_registry, capsys):
    install_distribution(
        tmp_path,
        "thirdparty-log",
        {
            "tp_log": """
            from clfusion.core.hookspecs import hookimpl

            @hookimpl
            def clfusion_after_experience(run, experience, metrics):
                pass

            @hookimpl
            def clfusion_after_run(run, results):
                pass
            """
        },
        {"clfusion.loggers": {"tp-log": "tp_log"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    sections = {}
    for line in out.splitlines():
        if not line.startswith(" "):
            sections[line.split(" ")[0].rstrip(":")] = current = []
        else:
            current.append(line.strip())
    assert set(sections) == {
        "strategies",
        "modalities",
        "benchmarks",
        "reports",
        "loggers",
        "metrics",
        "plugins",
    }
    assert any(
        line.startswith("fecam ") and line.endswith("[clfusion]") for line in sections["strategies"]
    )
    assert sections["loggers"][-1] == (
        "tp-log           clfusion_after_experience, clfusion_after_run  [thirdparty-log]"
    )
    assert sections["loggers"][0].startswith("mlflow           MLflow runs")
    assert "radar            clfusion_report_figures  [clfusion]" in sections["reports"]
    assert (
        "clfusion.loggers:thirdparty-log:tp-log  tp_log  hooks: clfusion_after_experience, "
        "clfusion_after_run" in sections["plugins"]
    )
    assert (
        "clfusion.modalities:clfusion:vision  clfusion_modalities.vision  hooks: "
        "clfusion_modalities" in sections["plugins"]
    )
    assert len(sections["plugins"]) == len(registry.plugin_list())


BROKEN_FIGURE = """
from clfusion.core.hookspecs import hookimpl


@hookimpl
def clfusion_report_figures(runs):  # fewer arguments than the spec: allowed
    return [run["noise"]["levels"] for run in runs]  # the old docs' example: noise is null
"""


def test_a_failing_figure_plugin_is_named_and_the_rest_is_written(tmp_path, fresh_registry, capsys):
    install_distribution(
        tmp_path,
        "thirdparty-badfig",
        {"tp_badfig": BROKEN_FIGURE},
        {"clfusion.reports": {"bad": "tp_badfig"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    code = main(["report", str(_results(tmp_path / "run")), "--out", str(tmp_path / "r")])
    out, err = capsys.readouterr()
    assert code == 1
    assert err.strip().splitlines() == [
        "clfusion: error: figure plugin clfusion.reports:thirdparty-badfig:bad failed: "
        "TypeError: 'NoneType' object is not subscriptable"
    ]
    assert (tmp_path / "r" / "matrix-fetril.png").is_file()
    assert (tmp_path / "r" / "radar-b.png").is_file()
    report = (tmp_path / "r" / "report.md").read_text()
    assert "(matrix-fetril.png)" in report and "thirdparty-badfig:bad failed" in report
    assert "wrote" in out


def _results(folder: Path) -> Path:
    """A results.json of one seed, one domain and three experiences (enough for a radar)."""
    folder.mkdir(parents=True)
    plan = [{"index": j, "domain": "d", "domain_index": j, "classes": [j]} for j in range(3)]
    result = {
        "strategy": "fetril",
        "benchmark": "b",
        "domains": ["d"],
        "seeds": [0],
        "A_D": {"mean": 50.0, "std": 0.0},
        "A_T": {"d": {"mean": 50.0, "std": 0.0}},
        "a_t": {"d": [[60.0, 50.0, 40.0]]},
        "noise": None,
        "per_seed": [
            {
                "seed": 0,
                "plan": plan,
                "matrix": [[60.0, None, None], [30.0, 50.0, None], [20.0, 30.0, 40.0]],
            }
        ],
    }
    (folder / "results.json").write_text(json.dumps(result))
    return folder


def test_broken_plugin_is_named(tmp_path, fresh_registry):
    install_distribution(
        tmp_path, "broken", {}, {"clfusion.strategies": {"broken": "no_such_module_x"}}
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    with pytest.raises(ClfusionError, match="plugin 'broken' of distribution 'broken'"):
        registry.strategies()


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
