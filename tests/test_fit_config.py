"""Tuned parameters reach the saved model: ``fit --params best_params.json`` (the file
``tune`` writes; ``--param`` wins over it) and ``--config FILE`` for ``fit`` and ``tune`` as
for ``bench`` (flags win over the file; a bad file is one line)."""

from __future__ import annotations

import json

import pytest

from clfusion.cli.main import main


def _run(capsys, *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def _params(model) -> dict:
    return json.loads((model / "model.json").read_text())["strategy"]["params"]


def test_tune_then_fit_with_its_best_params(digits_npz, tmp_path, capsys):
    tuned = tmp_path / "tune"
    code, err = _run(
        capsys, "tune", "--strategy", "exfecam", "--data", str(digits_npz), "--param",
        "beta=0.2:0.8", "--trials", "2", "--seeds", "1", "--quiet", "--out", str(tuned),
    )  # fmt: skip
    assert code == 0, err
    best = json.loads((tuned / "best_params.json").read_text())["params"]
    model = tmp_path / "m"
    argv = ["fit", "--strategy", "exfecam", "--data", str(digits_npz), "--quiet"]
    code, err = _run(
        capsys, *argv, "--params", str(tuned / "best_params.json"), "--param", "floor=0.001",
        "--out", str(model),
    )  # fmt: skip
    assert code == 0, err
    saved = _params(model)
    assert 0.2 <= saved["beta"] <= 0.8 and saved["beta"] == best["beta"] != 0.5  # not default
    assert saved["floor"] == 0.001  # --param wins over the file
    other = ["fit", "--strategy", "fecam", "--data", str(digits_npz), "--out", str(tmp_path / "f")]
    code, err = _run(capsys, *other, "--params", str(tuned / "best_params.json"))
    assert code == 2 and "strategy 'exfecam', not 'fecam'" in err and err.count("\n") == 1


def test_fit_reads_a_yaml_config_and_flags_win(digits_npz, tmp_path, capsys):
    cfg = tmp_path / "fit.yaml"
    cfg.write_text(
        f"strategy: exfecam\ndata: {digits_npz}\nparam: {{beta: 0.3, floor: 0.01}}\n"
        "unknown-quantile: 0.8\nquiet: true\n"
    )
    model = tmp_path / "m"
    code, err = _run(
        capsys, "fit", "--config", str(cfg), "--param", "beta=0.4", "--out", str(model)
    )
    assert code == 0, err
    info = json.loads((model / "model.json").read_text())
    assert info["strategy"]["params"]["beta"] == 0.4 and info["strategy"]["params"]["floor"] == 0.01
    assert info["unknown_quantile"] == 0.8 and info["strategy"]["name"] == "exfecam"


def test_tune_reads_a_config(digits_npz, tmp_path, capsys):
    cfg = tmp_path / "tune.json"
    cfg.write_text(json.dumps({
        "strategy": "exfecam", "data": str(digits_npz), "param": {"beta": "0.2:0.8", "floor": 0.01},
        "trials": 1, "seeds": 1, "quiet": True,
    }))  # fmt: skip
    out = tmp_path / "t"
    code, err = _run(capsys, "tune", "--config", str(cfg), "--out", str(out))
    assert code == 0, err
    best = json.loads((out / "best_params.json").read_text())
    assert best["strategy"] == "exfecam" and 0.2 <= best["params"]["beta"] <= 0.8
    assert best["params"]["floor"] == 0.01


@pytest.mark.parametrize(
    ("command", "text", "message"),
    [
        ("fit", '{"strategy": "exfecam", "sedes": 2}', "unknown option 'sedes' (options: "),
        ("fit", '{"pretrain": "sometimes"}', "pretrain must be one of disjoint, shared"),
        ("fit", "{}", "fit needs --strategy (or 'strategy' in --config)"),
        ("tune", '{"trials": "many"}', "trials: 'many' is not a valid value"),
        ("tune", "{}", "tune needs --strategy (or 'strategy' in --config)"),
        ("tune", '{"param": 3}', "param must be a mapping of name to range or value"),
    ],
)
def test_bad_configs_are_one_line(digits_npz, tmp_path, capsys, command, text, message):
    cfg = tmp_path / "c.json"
    cfg.write_text(text)
    argv = [command, "--config", str(cfg), "--data", str(digits_npz), "--out", str(tmp_path / "o")]
    code, err = _run(capsys, *argv)
    assert code == 2 and message in err and err.count("\n") == 1, err
