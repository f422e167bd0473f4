"""The logger and report-figure examples of ``docs/plugins.md``, installed as written in a
fake distribution, and a third-party logger recording its calls, all on one real bench run
(the ``digits_npz`` features, so it is fast)."""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
from pathlib import Path

import pytest
from fakedist import install_distribution

from clfusion.cli.main import main
from clfusion.core import registry

DOCS = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"

RECORDER = """
from clfusion.core.hookspecs import hookimpl

CALLS = []


@hookimpl
def clfusion_before_experience(run, experience):
    CALLS.append(("before", run["strategy"], run["seed"], experience["index"]))


@hookimpl
def clfusion_after_experience(run, experience, metrics):
    CALLS.append(("after", run["strategy"], run["seed"], experience["index"], metrics["a_t"]))


@hookimpl
def clfusion_after_run(run, results):
    CALLS.append(("run", run["strategy"], run["seed"], results["A_D"]))
"""


def doc_example(group: str) -> tuple[dict[str, str], dict[str, str]]:
    """The example of ``group`` in docs/plugins.md: its entry points (from the toml block)
    and its module sources (python blocks starting ``# mypkg/<module>.py``)."""
    text = DOCS.read_text(encoding="utf-8")
    blocks = re.findall(r"```(toml|python)\n(.*?)```", text, flags=re.S)
    entry_points: dict[str, str] = {}
    for lang, body in blocks:
        if lang == "toml" and f'[project.entry-points."{group}"]' in body:
            for name, value in re.findall(r'^([\w-]+) = "(mypkg\.[\w.]+)"$', body, flags=re.M):
                entry_points[name] = value
    assert entry_points, f"no {group} example in {DOCS}"
    modules = {}
    for lang, body in blocks:
        head = re.match(r"# (mypkg/[\w/]+)\.py\n", body)
        if lang == "python" and head:
            modules[head.group(1).replace("/", ".")] = body
    wanted = {m: modules[m] for m in entry_points.values()}  # KeyError: the doc lost a module
    return entry_points, wanted


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """mypkg (the docs' logger and figure) and thirdparty-recorder, installed."""
    site = tmp_path_factory.mktemp("site")
    logger_eps, logger_mods = doc_example("clfusion.loggers")
    report_eps, report_mods = doc_example("clfusion.reports")
    install_distribution(
        site,
        "mypkg",
        {**logger_mods, **report_mods},
        {"clfusion.loggers": logger_eps, "clfusion.reports": report_eps},
    )
    install_distribution(
        site,
        "thirdparty-recorder",
        {"tp_recorder": RECORDER},
        {"clfusion.loggers": {"recorder": "tp_recorder"}},
    )
    return site


@pytest.fixture
def installed(site, monkeypatch):
    monkeypatch.syspath_prepend(str(site))
    registry.reset()
    yield site
    registry.reset()
    for name in [m for m in sys.modules if m == "mypkg" or m.startswith(("mypkg.", "tp_"))]:
        monkeypatch.delitem(sys.modules, name)


@pytest.fixture(scope="module")
def bench_run(site, digits_npz, tmp_path_factory):
    """``clfusion bench`` of exfecam, two seeds, two experiences per domain, with the
    plugins installed: the run folder, bench's stderr and the recorder's calls."""
    out = tmp_path_factory.mktemp("bench") / "run"
    argv = ["bench", "--strategy", "exfecam", "--data", str(digits_npz), "--seeds", "2"]
    argv += ["--experiences", "2", "--quiet", "--out", str(out)]
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(site))
        registry.reset()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(argv)
            calls = list(sys.modules["tp_recorder"].CALLS)
        finally:
            registry.reset()
            for name in [m for m in sys.modules if m.startswith(("mypkg", "tp_"))]:
                mp.delitem(sys.modules, name)
    assert code == 0, err.getvalue()
    return out, err.getvalue(), calls


def test_a_third_party_logger_records_the_run(bench_run):
    out, _, calls = bench_run
    result = json.loads((out / "results.json").read_text())
    expected = []
    for seed, per_seed in enumerate(result["per_seed"]):
        a_t = [a for d in result["domains"] for a in per_seed["a_t"][d]]
        for index in range(4):  # 2 domains x 2 experiences
            expected.append(("before", "exfecam", seed, index))
            expected.append(("after", "exfecam", seed, index, a_t[index]))
        expected.append(("run", "exfecam", seed, per_seed["A_D"]))
    assert calls == expected


def test_the_docs_logger_example_works(bench_run):
    _, err, _ = bench_run
    lines = [line for line in err.splitlines() if line.startswith("exfecam seed")]
    assert len(lines) == 2 * (4 + 1)
    assert lines[0].startswith("exfecam seed 0: experience 0 (pixels) a_t ")
    assert re.fullmatch(r"exfecam seed 1: A_D \d+\.\d %", lines[-1])


def test_the_docs_report_example_works_on_a_real_results_json(
    bench_run, installed, tmp_path, capsys
):
    out, _, _ = bench_run
    assert json.loads((out / "results.json").read_text())["noise"] is None
    code = main(["report", str(out), "--out", str(tmp_path)])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    png = tmp_path / "mypkg-bars-folder.png"
    assert f"wrote {png}" in stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 1000
    assert "(mypkg-bars-folder.png)" in (tmp_path / "report.md").read_text()


def test_list_shows_the_docs_plugins(installed, capsys):
    assert main(["list"]) == 0
    loggers = capsys.readouterr().out.split("loggers:")[1].split("plugins")[0]
    assert "mypkg-progress   clfusion_after_experience, clfusion_after_run  [mypkg]" in loggers
    assert "recorder         clfusion_after_experience, clfusion_after_run, " in loggers
