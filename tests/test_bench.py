"""The ``clfusion`` command end to end: argument errors, and short runs on real data."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from realdata import assert_learns, fsdd, mnist_files

from clfusion.cli.main import main


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "--strategy", "nope"], "unknown strategy 'nope'"),
        (["bench", "--strategy", "exfecam", "--data", "/no/such/folder"], "data not found"),
        (["bench", "--strategy", "exfecam", "--param", "speed=3"], "no parameter 'speed'"),
        (["bench", "--strategy", "exfecam", "--param", "mode=fast"], "mode must be one of"),
        (["bench", "--strategy", "exfecam", "--benchmark", "folder"], "needs --data"),
        (["bench", "--strategy", "exfecam", "--seeds", "0"], "at least 1"),
        (["bench", "--strategy", "exfecam", "--threads", "0"], "--threads must be an integer"),
        (["bench", "--strategy", "exfecam", "--experiences", "0"], "--experiences must be an"),
        (["bench", "--strategy", "exfecam", "--batch-size", "-1"], "--batch-size must be an"),
        (
            ["bench", "--strategy", "exfecam", "--classes-per-experience", "0"],
            "--classes-per-experience must be an",
        ),
        (
            ["bench", "--strategy", "exfecam", "--experiences", "2", "--classes-per-experience"]
            + ["2"],
            "not both",
        ),
        (["bench", "--strategy", "exfecam", "--jobs", "0"], "--jobs must be an integer"),
        (["bench"], "bench needs --strategy (or 'strategy' in --config)"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_invalid_arguments_exit_2_with_one_line(capsys, argv, message):
    code, _, err = _run(capsys, *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_list_names_every_builtin(capsys):
    code, out, _ = _run(capsys, "list")
    assert code == 0
    for name in ("exfecam", "fecam", "vision", "audio", "features", "av-digits", "folder"):
        assert f"  {name} " in out


def _small_real_folder(root: Path, per_class: int = 24, classes: int = 4) -> None:
    """A manifest folder of real MNIST images (``per_class`` a class) and real FSDD recordings
    (6 speakers x 8 takes a class), copied from the vendored av-digits, splits left empty so
    clfusion carves pre-training and test rows. The recordings name no speaker group: carved by
    speaker, 20% of 6 speakers pre-trains on one or two voices and tests on a voice never heard,
    which is near chance at this size (group carving is tested in test_stream.py)."""
    root.mkdir()
    (root / "img").mkdir()
    rows = []
    for label, png in mnist_files(per_class, range(classes)):
        shutil.copy(png, root / "img" / png.name)
        rows.append([f"img/{png.name}", label, "vision", "", "", "camera"])
    (root / "wav").mkdir()
    for label in range(classes):
        for speaker in ("george", "jackson", "lucas", "theo", "yweweler", "nicolas"):
            for take in range(8):
                wav = fsdd(label, speaker, take)
                shutil.copy(wav, root / "wav" / wav.name)
                rows.append([f"wav/{wav.name}", label, "audio", "", "", "microphone"])
    with open(root / "manifest.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["path", "label", "modality", "group", "split", "domain"])
        writer.writerows(rows)


@pytest.mark.slow
def test_bench_on_a_real_manifest_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "data"
    _small_real_folder(data)
    out = tmp_path / "out"
    code, stdout, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(data),
        "--seeds",
        "2",
        "--experiences",
        "2",
        "--pretrain",
        "shared",
        "--quiet",
        "--out",
        str(out),
        "--save-model",
    )
    assert code == 0, err
    assert "carved" in err  # the output says pre-training rows were carved
    result = json.loads((out / "results.json").read_text())
    assert result["strategy"] == "exfecam" and result["seeds"] == [0, 1]
    assert result["domains"] == ["camera", "microphone"]
    for dom in result["domains"]:
        assert len(result["a_t"][dom]) == 2 and all(len(s) == 2 for s in result["a_t"][dom])
        assert 0 <= result["A_T"][dom]["mean"] <= 100
    # 4 classes in 2 experiences: chance A_T is (50 + 25) / 2 = 37.5%, pure forgetting (the
    # latest experience right, the earlier one wrong) (100 + 50) / 2 = 75%; both from the plan
    assert_learns(result)
    assert result["memory_bytes"] > 0 and result["seconds"]["mean"] > 0
    assert "A_D" in stdout and (out / "model.safetensors").is_file()
    assert (out / "model" / "manifest.json").is_file()  # the bundle clfusion predict reads
    # the second run reuses the cached extractors
    code, _, err = _run(
        capsys,
        "bench",
        "--strategy",
        "fecam",
        "--data",
        str(data),
        "--seeds",
        "1",
        "--experiences",
        "2",
        "--pretrain",
        "shared",
        "--quiet",
        "--out",
        str(tmp_path / "out2"),
    )
    assert code == 0 and err.count("loaded from cache") == 2


@pytest.mark.slow  # pre-trains twice on a cold cache
def test_same_seed_and_threads_give_identical_results(tmp_path, capsys, monkeypatch):
    """Two cold-cache runs with one seed and ``--threads 1`` pre-train, learn and score alike;
    the thread count is recorded."""
    data = tmp_path / "data"
    _small_real_folder(data, per_class=12, classes=3)
    results = []
    for run in ("a", "b"):
        monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / f"cache-{run}"))
        out = tmp_path / run
        argv = ["bench", "--strategy", "exfecam", "--data", str(data), "--seeds", "1"]
        argv += ["--experiences", "1", "--pretrain", "shared", "--threads", "1"]
        code, _, err = _run(capsys, *argv, "--quiet", "--out", str(out))
        assert code == 0, err
        results.append(json.loads((out / "results.json").read_text()))
    assert results[0]["threads"] == results[1]["threads"] == 1
    for key in ("A_D", "A_T", "a_t", "final", "fused", "memory_bytes"):
        assert results[0][key] == results[1][key]


def test_bad_data_exits_1_naming_the_row(tmp_path, capsys):
    data = tmp_path / "bad"
    data.mkdir()
    (data / "broken.png").write_bytes(b"not a png at all")
    (data / "ok.png").write_bytes(b"also not")
    (data / "manifest.csv").write_text(
        "path,label,modality\nbroken.png,0,vision\nok.png,0,vision\n"
        + "".join(f"x{i}.png,1,vision\n" for i in range(2))
    )
    for i in range(2):
        (data / f"x{i}.png").write_bytes(b"nope")
    code, _, err = _run(capsys, "bench", "--strategy", "exfecam", "--data", str(data), "--quiet")
    assert code == 1
    assert "row 2" in err and "broken.png" in err
    assert len(err.strip().splitlines()) == 1


#: the stored run of the README's headline command (docs/results/, tools/doc_tables.py)
HEADLINE = Path(__file__).resolve().parents[1] / "docs" / "results" / "av-digits-disjoint"


@pytest.mark.slow
def test_main_job_lands_inside_the_interval_the_readme_states(tmp_path, capsys):
    """The README's main job, as a fresh machine runs it (3 seeds, each its own extractor):
    both domains learned, and its A_D and final accuracy inside the 95% intervals of the
    stored run the README quotes; where its extractors are the stored ones, bit for bit the
    same numbers."""
    from clfusion.experiment import uncertainty

    out = tmp_path / "out"
    code, _, err = _run(capsys, "bench", "--strategy", "exfecam", "--quiet", "--out", str(out))
    assert code == 0, err
    result = json.loads((out / "results.json").read_text())
    assert result["domains"] == ["vision", "audio"] and result["extractor_draws"] == "per-seed"
    # 4 of the 10 digits pre-train only: 6 stream classes, two per experience
    assert [len(result["a_t"][d][0]) for d in result["domains"]] == [3, 3]
    assert_learns(result)
    stored = json.loads((HEADLINE / "exfecam.json").read_text())
    assert result["test_rows"] == stored["test_rows"]
    a_d = uncertainty.seed_interval(uncertainty.seed_values(stored))
    assert a_d.low <= result["A_D"]["mean"] <= a_d.high, (result["A_D"], a_d)
    final = uncertainty.interval(uncertainty.rows_of(stored))
    mine = uncertainty.rows_of(result).statistic()
    assert final.low <= mine <= final.high, (mine, final)
    if result["provenance"]["extractors"] == stored["provenance"]["extractors"]:
        assert [s["A_D"] for s in result["per_seed"]] == [s["A_D"] for s in stored["per_seed"]]


def test_an_earlier_run_is_not_replaced_without_force(digits_npz, tmp_path, capsys):
    """A fecam run into the folder of an exfecam run is refused; ``--force`` replaces it."""
    out = tmp_path / "out"
    common = ["bench", "--data", str(digits_npz), "--seeds", "1", "--quiet", "--out", str(out)]
    code, _, err = _run(capsys, *common, "--strategy", "exfecam")
    assert code == 0, err
    before = (out / "results.json").read_bytes()
    code, _, err = _run(capsys, *common, "--strategy", "fecam")
    assert code == 2 and "already holds a run" in err and "--force" in err
    assert len(err.strip().splitlines()) == 1
    assert (out / "results.json").read_bytes() == before
    code, _, err = _run(capsys, *common, "--strategy", "fecam", "--force")
    assert code == 0, err
    assert json.loads((out / "results.json").read_text())["strategy"] == "fecam"


def test_help_shows_defaults_and_no_raw_markup(capsys):
    for argv in (["--help"], ["bench", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        text = capsys.readouterr().out
        assert "``" not in text
    assert "training batch size (default: 32)" in " ".join(text.split())
    assert "(default: None)" not in text and "(default: [])" not in text
