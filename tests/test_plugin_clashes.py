"""Name clashes between plugins never take the tool down: the built-in keeps the bare name,
another distribution's item of that name is reachable as ``DISTRIBUTION:NAME``, two
third-party items of one name only so; ``CLFUSION_PLUGINS`` exclusions block an entry point."""

from __future__ import annotations

import json

import pytest
from fakedist import install_distribution, strategy_module
from test_plugins import FIGURE, _results

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.experiment import comparison
from clfusion.experiment.plan import resolve_loggers


@pytest.fixture
def fresh_registry(monkeypatch):
    registry.reset()
    yield monkeypatch
    registry.reset()


def _sections(out: str) -> dict[str, list[str]]:
    """``clfusion list``'s output by section, each line stripped."""
    sections: dict[str, list[str]] = {}
    for line in out.splitlines():
        if not line.startswith(" "):
            sections[line.split(" ")[0].rstrip(":")] = current = []
        else:
            current.append(line.strip())
    return sections


def _third_party_fecam(site, monkeypatch, dist: str = "MyDist", ep: str = "my-fecam") -> None:
    install_distribution(
        site,
        dist,
        {"mydist_fecam": strategy_module("fecam")},
        {"clfusion.strategies": {ep: "mydist_fecam"}},
    )
    monkeypatch.syspath_prepend(str(site))


def test_a_builtin_name_offered_again_is_a_notice_and_both_are_reachable(
    tmp_path, fresh_registry, capsys
):
    _third_party_fecam(tmp_path, fresh_registry)
    builtin = registry.lookup("strategies", "fecam")
    other = registry.lookup("strategies", "mydist:fecam")
    assert registry.origins("strategies")["fecam"].distribution == "clfusion"
    assert other.description == "third-party nearest class mean" and other is not builtin
    assert other.name == "fecam"  # the class is unchanged; the registry knows it as mydist:fecam
    assert registry.lookup("strategies", "MyDist:fecam") is other  # canonicalised
    assert registry.lookup("strategies", "clfusion:fecam") is builtin
    assert registry.lookup("strategies", "exfecam").description.startswith("exFeCAM")
    assert registry.name_of("strategies", other) == "mydist:fecam"
    assert registry.name_of("strategies", builtin) == "fecam"

    assert main(["list"]) == 0
    strategies = _sections(capsys.readouterr().out)["strategies"]
    assert any(line.startswith("fecam ") and line.endswith("[clfusion]") for line in strategies)
    assert "mydist:fecam     third-party nearest class mean  [MyDist]" in strategies
    notes = [line for line in strategies if line.startswith("note:")]
    assert notes == [
        "note: distribution 'mydist' also offers the strategy 'fecam': use 'mydist:fecam'"
    ]


def test_all_runs_each_strategy_once_and_labels_have_no_colon(tmp_path, fresh_registry):
    """``--strategy all``: the bare-named strategies plus those reachable only qualified."""
    _third_party_fecam(tmp_path, fresh_registry)
    names = comparison.strategy_names("all")
    assert "fecam" in names and "mydist:fecam" in names and "exfecam" in names
    classes = [registry.lookup("strategies", n) for n in names]
    assert len(set(classes)) == len(classes)
    assert comparison.strategy_names("fecam,clfusion:fecam,mydist:fecam") == [
        "fecam",
        "mydist:fecam",
    ]
    jobs = comparison.plan_runs("mydist:fecam,fecam", None, {})
    assert [label for label, *_ in jobs] == ["mydist-fecam", "fecam"]


def test_bench_of_a_qualified_strategy_records_the_qualified_name(
    tmp_path, fresh_registry, digits_npz, one_thread
):
    _third_party_fecam(tmp_path / "site", fresh_registry)
    out = tmp_path / "run"
    argv = ["bench", "--strategy", "mydist:fecam,exfecam", "--data", str(digits_npz)]
    assert main([*argv, "--seeds", "1", "--quiet", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["exfecam", "mydist-fecam"]
    result = json.loads((out / "mydist-fecam" / "results.json").read_text())
    assert result["strategy"] == "mydist:fecam"
    assert json.loads((out / "exfecam" / "results.json").read_text())["strategy"] == "exfecam"


def test_two_third_party_plugins_of_one_name_are_reachable_only_qualified(
    tmp_path, fresh_registry, capsys
):
    for dist in ("alpha-ncm", "beta-ncm"):
        module = dist.replace("-", "_")
        install_distribution(
            tmp_path,
            dist,
            {module: strategy_module("ncm")},
            {"clfusion.strategies": {"ncm": module}},
        )
    fresh_registry.syspath_prepend(str(tmp_path))
    alpha = registry.lookup("strategies", "alpha-ncm:ncm")
    beta = registry.lookup("strategies", "beta-ncm:ncm")
    assert alpha is not beta and alpha.__module__ == "alpha_ncm" and beta.__module__ == "beta_ncm"
    assert {"alpha-ncm:ncm", "beta-ncm:ncm"} <= set(registry.strategies())
    assert "ncm" not in registry.strategies()
    with pytest.raises(UsageError, match="'alpha-ncm:ncm' or 'beta-ncm:ncm'"):
        registry.lookup("strategies", "ncm")

    assert main(["bench", "--strategy", "ncm"]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        "clfusion: error: several plugins offer the strategy 'ncm': use 'alpha-ncm:ncm' or "
        "'beta-ncm:ncm'"
    ]
    assert main(["list"]) == 0
    strategies = _sections(capsys.readouterr().out)["strategies"]
    assert any(line.startswith("alpha-ncm:ncm ") for line in strategies)
    assert any(line.startswith("beta-ncm:ncm ") for line in strategies)
    assert (
        "note: 2 distributions offer the strategy 'ncm' ('alpha-ncm', 'beta-ncm'): use "
        "'alpha-ncm:ncm' or 'beta-ncm:ncm'" in strategies
    )


NAMED = """
from clfusion.core.hookspecs import hookimpl


class Clash:
    name = {name!r}
    description = "someone else's {name}"
    needs_data = True
    extensions = (".xyz",)


@hookimpl
def clfusion_{kind}():
    return [{make}]
"""


@pytest.mark.parametrize(
    "kind, name",
    [("modalities", "features"), ("benchmarks", "folder"), ("loggers", "tensorboard")],
)
def test_a_modality_benchmark_or_logger_named_like_a_builtin(
    tmp_path, fresh_registry, capsys, kind, name
):
    make = "Clash" if kind == "loggers" else "Clash()"  # loggers are classes, the rest instances
    install_distribution(
        tmp_path,
        "other-dist",
        {f"other_{kind}": NAMED.format(name=name, kind=kind, make=make)},
        {f"clfusion.{kind}": {f"other-{name}": f"other_{kind}"}},
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    assert registry.origins(kind)[name].distribution == "clfusion"
    qualified = registry.lookup(kind, f"other-dist:{name}")
    assert qualified.description == f"someone else's {name}"
    assert registry.lookup(kind, name) is not qualified
    assert main(["list"]) == 0
    section = _sections(capsys.readouterr().out)[kind]
    what = registry.KINDS[kind]
    assert (
        f"note: distribution 'other-dist' also offers the {what} {name!r}: use 'other-dist:{name}'"
        in section
    )
    assert any(line.startswith(f"other-dist:{name} ") for line in section)
    if kind == "loggers":  # --logger other-dist:tensorboard gives the other distribution's
        [chosen] = resolve_loggers([f"other-dist:{name}"])
        assert type(chosen) is qualified


def test_figure_plugins_of_one_entry_point_name_from_two_distributions_both_run(
    tmp_path, fresh_registry
):
    """Report figures have no item name: every module of the group runs."""
    for dist in ("alpha-figs", "beta-figs"):
        module = dist.replace("-", "_")
        install_distribution(
            tmp_path / "site",
            dist,
            {module: FIGURE.format(png=f"{dist}.png")},
            {"clfusion.reports": {"bars": module}},
        )
    fresh_registry.syspath_prepend(str(tmp_path / "site"))
    code = main(["report", str(_results(tmp_path / "run")), "--out", str(tmp_path / "r")])
    assert code == 0
    written = {p.name for p in (tmp_path / "r").iterdir()}
    assert {"alpha-figs.png", "beta-figs.png", "radar-b.png"} <= written


@pytest.mark.parametrize(
    "value, bare_from",
    [
        ("-strategies:mydist:fecam", "clfusion"),  # the third party's entry point is blocked
        ("-strategies:clfusion:fecam", "MyDist"),  # the third party's fecam gets the bare name
        ("fecam,-clfusion.strategies:clfusion:fecam", "MyDist"),  # with a selector
    ],
)
def test_an_exclusion_blocks_one_entry_point(tmp_path, fresh_registry, capsys, value, bare_from):
    _third_party_fecam(tmp_path, fresh_registry, ep="fecam")
    fresh_registry.setenv(registry.ENV_RESTRICT, value)
    assert registry.origins("strategies")["fecam"].distribution == bare_from
    assert registry.notes("strategies") == []
    blocked_dist = "mydist" if bare_from == "clfusion" else "clfusion"
    assert [b.lower() for b in registry.blocked()] == [f"clfusion.strategies:{blocked_dist}:fecam"]
    assert ("exfecam" in registry.strategies()) == (not value.startswith("fecam,"))
    assert {"vision", "features"} <= set(registry.modalities())
    assert main(["list"]) == 0
    plugins = _sections(capsys.readouterr().out)["plugins"]
    assert (
        plugins[-1].lower()
        == f"clfusion.strategies:{blocked_dist}:fecam  blocked by clfusion_plugins"
    )


def test_an_excluded_broken_plugin_is_never_imported(tmp_path, fresh_registry):
    install_distribution(
        tmp_path, "broken", {}, {"clfusion.strategies": {"broken": "no_such_module_x"}}
    )
    fresh_registry.syspath_prepend(str(tmp_path))
    fresh_registry.setenv(registry.ENV_RESTRICT, "-broken")
    assert {"fecam", "exfecam"} <= set(registry.strategies())


@pytest.mark.parametrize(
    "value, message",
    [
        ("-no-such-plugin", "no installed plugin matches '-no-such-plugin'"),
        ("fecam,-benchmarks:fecam", "no installed plugin matches '-benchmarks:fecam'"),
        ("-", "'-' is not NAME, GROUP:NAME or GROUP:DISTRIBUTION:NAME"),
    ],
)
def test_an_exclusion_matching_nothing_is_one_line(fresh_registry, capsys, value, message):
    fresh_registry.setenv(registry.ENV_RESTRICT, value)
    assert main(["list"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_a_saved_qualified_strategy_loads_as_itself(tmp_path, fresh_registry):
    """A saved model records the name the registry lists the class under, not ``cls.name``."""
    import numpy as np

    from clfusion.core.strategy import load_strategy

    _third_party_fecam(tmp_path / "site", fresh_registry)
    other = registry.lookup("strategies", "mydist:fecam")
    X, y = np.arange(12, dtype=np.float32).reshape(6, 2), np.array([0, 0, 0, 1, 1, 1])
    other().partial_fit(X, y, "d").save(tmp_path / "m.safetensors")
    assert type(load_strategy(tmp_path / "m.safetensors", registry.strategies())) is other
