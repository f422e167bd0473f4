"""The saved model (``clfusion fit/predict/learn/merge``, :class:`clfusion.Model`): a bundle
fitted on real vendored av-digits files predicts identically in a fresh process; every
corruption is one line and exit 1; learn and merge equal one learner over all rows."""

from __future__ import annotations

import csv
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clfusion import Model
from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.bundle import MANIFEST, sha256
from clfusion.core.errors import UsageError

AV = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "av_digits"
KNOWN = ("0", "1", "2")
LIMITS = {"pretrain": 15, "train": 10, "test": 5}


def _subset(folder: Path, keep, splits, limits=LIMITS, domains=("vision", "audio")) -> Path:
    """A manifest folder of some av-digits rows (symbolic links to the vendored files)."""
    rows = list(csv.DictReader((AV / "manifest.csv").read_text().splitlines()))
    out, count = [], {}
    for r in rows:
        key = (r["domain"], r["split"], r["label"])
        count[key] = count.get(key, 0) + 1
        if (
            r["label"] in keep
            and r["split"] in splits
            and r["domain"] in domains
            and count[key] <= limits[r["split"]]
        ):
            out.append(r)
    for r in out:
        (folder / r["path"]).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(AV / r["path"], folder / r["path"])
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(out)
    return folder


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A model fitted on 3 digits (pre-training and train rows) and a folder of test rows of
    those digits plus digit 3, which the model never saw."""
    import torch

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("model")
    cache = root / "cache"
    train = _subset(root / "train", KNOWN, ("pretrain", "train"))
    test = _subset(root / "test", (*KNOWN, "3"), ("test",))
    model = Model.fit("exfecam", data=train, pretrain_protocol="shared", cache=cache)
    path = model.save(root / "model")
    return model, path, test


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "clfusion.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.slow  # a CLI process that imports torch and decodes real files (the fast
# round trip of every strategy's bundle is tests/test_bundle_round_trip.py)
def test_fresh_process_predicts_as_the_model_in_memory(fitted, tmp_path):
    model, path, test = fitted
    expected = model.predict(test)
    out = tmp_path / "predictions.csv"
    done = _run_cli("predict", "--model", str(path), "--data", str(test), "--out", str(out))
    assert done.returncode == 0, done.stderr
    got = list(csv.DictReader(out.read_text().splitlines()))
    assert [r["prediction"] for r in got] == [r["prediction"] for r in expected]
    assert [int(r["unknown"]) for r in got] == [r["unknown"] for r in expected]
    assert [r["fused"] for r in got] == [r["fused"] for r in expected]
    assert list(got[0]) == ["path", "domain", "group", "label", "prediction", "score"] + [
        "unknown",
        "p_known",
        "fused",
        "fused_unknown",
    ]
    assert [float(r["p_known"]) for r in got] == pytest.approx([r["p_known"] for r in expected])
    assert "accuracy vision" in done.stderr and "unknown rate, unknown classes" in done.stderr
    known = [r for r in expected if r["label"] in KNOWN]
    assert np.mean([r["prediction"] == r["label"] for r in known]) > 0.8
    assert {r["prediction"] for r in expected} <= set(KNOWN)


def test_loaded_model_scores_equal(fitted):
    model, path, test = fitted
    loaded = Model.load(path)
    assert loaded.classes == model.classes and list(loaded.domains) == ["vision", "audio"]
    a, b = model.predict(test), loaded.predict(test)
    assert [r["score"] for r in a] == [r["score"] for r in b]
    assert loaded.domains["audio"].prep_state is None or loaded.domains["audio"].prep_state


def test_unknown_class_scores_lower_and_is_flagged_no_less(fitted):
    from sklearn.metrics import roc_auc_score

    model, _, test = fitted
    records = model.predict(test)
    novel = np.array([r["label"] not in KNOWN for r in records])
    flags = np.array([r["unknown"] for r in records])
    for domain in ("vision", "audio"):
        mine = np.array([r["domain"] == domain for r in records])
        scores = np.array([r["score"] for r in records])[mine]
        assert roc_auc_score(novel[mine], -scores) > 0.7
    assert flags[novel].mean() >= flags[~novel].mean()
    assert flags[~novel].mean() <= 0.2


def test_domain_not_in_model_is_one_line(fitted, tmp_path, capsys):
    _, path, test = fitted
    data = tmp_path / "tactile"
    data.mkdir()
    (data / "a.csv").write_text("1,2\n3,4\n")
    (data / "manifest.csv").write_text("path,label,modality,domain\na.csv,0,tactile,touch\n")
    assert main(["predict", "--model", str(path), "--data", str(data)]) == 1
    err = capsys.readouterr().err.strip()
    assert "'touch' is not in the model (it has vision, audio)" in err and "\n" not in err


def _copy(path: Path, to: Path) -> Path:
    import shutil

    shutil.copytree(path, to)
    return to


def _rehash(model: Path, name: str) -> None:
    manifest = json.loads((model / MANIFEST).read_text())
    manifest["files"][name] = sha256(model / name)
    (model / MANIFEST).write_text(json.dumps(manifest))


def _truncate(m: Path) -> str:
    f = m / "strategy.safetensors"
    f.write_bytes(f.read_bytes()[:1000])
    return "strategy.safetensors: content does not match"


def _flip(m: Path) -> str:
    f = m / "domains" / "0" / "extractor.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 1
    f.write_bytes(bytes(data))
    return "extractor.safetensors: content does not match"


def _missing(m: Path) -> str:
    (m / "unknown.safetensors").unlink()
    return "unknown.safetensors: missing"


def _newer(m: Path) -> str:
    manifest = json.loads((m / MANIFEST).read_text())
    manifest["format"] = 99
    (m / MANIFEST).write_text(json.dumps(manifest))
    return "model format 99"


def _pickle(m: Path) -> str:
    (m / "strategy.safetensors").write_bytes(pickle.dumps({"a": 1}))
    _rehash(m, "strategy.safetensors")
    return "pickles are never loaded"


def _manifest_cut(m: Path) -> str:
    f = m / MANIFEST
    f.write_text(f.read_text()[:40])
    return "manifest.json: not valid JSON"


def _other_extractor(m: Path) -> str:
    from safetensors.numpy import load_file, save_file

    f = m / "domains" / "1" / "extractor.safetensors"
    weights = load_file(str(f))
    name = next(k for k, v in weights.items() if v.dtype.kind == "f")
    weights[name] = weights[name] + 0.01
    save_file(weights, str(f))
    _rehash(m, "domains/1/extractor.safetensors")
    return "is not the one strategy.safetensors' prototypes were learned with"


@pytest.mark.parametrize(
    "damage", [_truncate, _flip, _missing, _newer, _pickle, _manifest_cut, _other_extractor]
)
def test_damaged_bundle_is_one_line_exit_1(fitted, tmp_path, capsys, damage):
    _, path, test = fitted
    broken = _copy(path, tmp_path / "broken")
    expected = damage(broken)
    assert main(["predict", "--model", str(broken), "--data", str(test)]) == 1
    err = capsys.readouterr().err.strip()
    assert expected in err and str(broken) in err, err
    assert "\n" not in err and "Traceback" not in err


def test_save_over_an_old_bundle_replaces_it_whole(fitted, tmp_path):
    model, path, _ = fitted
    target = _copy(path, tmp_path / "m")
    model.history.append({"note": "second save"})
    model.save(target)
    model.history.pop()
    assert Model.load(target).history[-1] == {"note": "second save"}
    assert [p.name for p in tmp_path.iterdir()] == ["m"]  # no temporary folder left


# -- learn and merge over feature vectors (identity extractors: exact and fast) -----------


def _npz_rows(src: Path, dest: Path, keep) -> Path:
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    mask = keep(arrays)
    np.savez(dest, **{k: v[mask] for k, v in arrays.items()})
    return dest


def _scores(model: Model, src: Path) -> np.ndarray:
    with np.load(src) as data:
        X, dom = data["X"], data["domain"]
    return np.concatenate(
        [model.strategy.decision_function(X[dom == d], d) for d in ("pixels", "voice")]
    )


def test_learn_new_class_equals_one_fit(digits_npz, tmp_path):
    first = _npz_rows(digits_npz, tmp_path / "a.npz", lambda a: a["y"] < 6)
    rest = _npz_rows(digits_npz, tmp_path / "b.npz", lambda a: a["y"] >= 6)
    model = Model.fit("exfecam", data=first)
    model.save(tmp_path / "m")
    assert main(["learn", "--model", str(tmp_path / "m"), "--data", str(rest)]) == 0
    learned = Model.load(tmp_path / "m")
    once = Model.fit("exfecam", data=digits_npz)
    assert learned.classes == once.classes == [str(c) for c in range(10)]
    np.testing.assert_allclose(_scores(learned, digits_npz), _scores(once, digits_npz), rtol=1e-6)


def test_learn_more_rows_of_known_classes_equals_one_fit(digits_npz, tmp_path):
    with np.load(digits_npz) as data:
        half = np.arange(len(data["y"])) % 2 == 0
    a = _npz_rows(digits_npz, tmp_path / "a.npz", lambda _: half)
    b = _npz_rows(digits_npz, tmp_path / "b.npz", lambda _: ~half)
    model = Model.fit("exfecam", data=a)
    model.learn(b)
    once = Model.fit("exfecam", data=digits_npz)
    np.testing.assert_allclose(_scores(model, digits_npz), _scores(once, digits_npz), rtol=1e-6)


def test_merge_equals_one_learner(digits_npz, tmp_path):
    with np.load(digits_npz) as data:
        half = np.arange(len(data["y"])) % 2 == 0
    a = _npz_rows(digits_npz, tmp_path / "a.npz", lambda _: half)
    b = _npz_rows(digits_npz, tmp_path / "b.npz", lambda _: ~half)
    Model.fit("exfecam", data=a).save(tmp_path / "ma")
    Model.fit("exfecam", data=b).save(tmp_path / "mb")
    out = tmp_path / "merged"
    assert main(["merge", str(tmp_path / "ma"), str(tmp_path / "mb"), "--out", str(out)]) == 0
    once = Model.fit("exfecam", data=digits_npz)
    merged = Model.load(out)
    np.testing.assert_allclose(_scores(merged, digits_npz), _scores(once, digits_npz), rtol=1e-6)


def test_merge_refuses_other_extractors_and_unmergeable(fitted, digits_npz, tmp_path, capsys):
    import torch

    _, path, _ = fitted
    other = Model.load(path)  # the same model with the vision extractor pre-trained otherwise
    with torch.no_grad():
        next(other.domains["vision"].extractor.blocks.parameters()).add_(1e-3)
    other.save(tmp_path / "other")
    assert main(["merge", str(path), str(tmp_path / "other"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot merge: domain 'vision' has other extractors in model 1 (sha256 " in err
    assert "\n" not in err and not (tmp_path / "x").exists()
    a = Model.fit("fecam", data=digits_npz)
    with pytest.raises(UsageError, match="cannot be merged where both learned a class") as err:
        a.merge(Model.fit("fecam", data=digits_npz))
    assert "\n" not in str(err.value)
    with pytest.raises(UsageError, match="same parameters"):
        a.merge(Model.fit("fecam", data=digits_npz, params={"beta": 1.0}))


def test_fecam_merge_of_other_domains_equals_one_learner(digits_npz, tmp_path):
    pixels = _npz_rows(digits_npz, tmp_path / "a.npz", lambda a: a["domain"] == "pixels")
    voice = _npz_rows(digits_npz, tmp_path / "b.npz", lambda a: a["domain"] == "voice")
    Model.fit("fecam", data=pixels).save(tmp_path / "ma")
    Model.fit("fecam", data=voice).save(tmp_path / "mb")
    out = tmp_path / "merged"
    assert main(["merge", str(tmp_path / "ma"), str(tmp_path / "mb"), "--out", str(out)]) == 0
    merged = Model.load(out)
    once = Model.fit("fecam", data=digits_npz)
    assert list(merged.domains) == ["pixels", "voice"] and merged.strategy.tasks_ == 2
    np.testing.assert_allclose(_scores(merged, digits_npz), _scores(once, digits_npz), rtol=1e-9)


def test_failed_save_leaves_the_old_bundle(fitted, tmp_path, monkeypatch):
    model, path, test = fitted
    target = _copy(path, tmp_path / "m")

    def crash():
        raise OSError("disk full")

    monkeypatch.setattr(model.strategy, "state_arrays", crash)
    with pytest.raises(OSError, match="disk full"):
        model.save(target)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["m"]
    assert [r["prediction"] for r in Model.load(target).predict(test)] == [
        r["prediction"] for r in model.predict(test)
    ]


@pytest.mark.parametrize("strategy", ["fetril", "fecam"])
def test_other_feature_strategies_round_trip(strategy, digits_npz, tmp_path):
    model = Model.fit(strategy, data=digits_npz)
    loaded = Model.load(model.save(tmp_path / "m"))
    # equal up to the last bits (a loaded array's memory layout changes the BLAS path)
    np.testing.assert_allclose(_scores(loaded, digits_npz), _scores(model, digits_npz), rtol=1e-12)


def test_paper_mode_and_paired_strategies_refused(digits_npz, tmp_path, capsys):
    paper = Model.fit("exfecam", data=digits_npz, params={"mode": "paper"})
    with pytest.raises(UsageError, match="mode=exact"):
        paper.merge(Model.fit("exfecam", data=digits_npz, params={"mode": "paper"}))
    out = str(tmp_path / "m")
    assert main(["fit", "--strategy", "naive-concat", "--data", str(digits_npz), "--out", out]) == 2
    assert "paired or raw inputs" in capsys.readouterr().err


def test_unknown_quantile_sets_the_operating_point(digits_npz, tmp_path):
    loose = Model.fit("exfecam", data=digits_npz)
    tight = Model.fit("exfecam", data=digits_npz, unknown_quantile=0.5)
    assert Model.load(tight.save(tmp_path / "m")).unknown_quantile == 0.5
    with np.load(digits_npz) as data:
        X, dom = data["X"], data["domain"]
    for d in ("pixels", "voice"):
        assert all(np.array_equal(tight.calibration[d][c], loose.calibration[d][c])
                   for c in loose.calibration[d])  # fmt: skip
        rows = list(X[dom == d])
        assert tight.classify(d, rows)[2].sum() > loose.classify(d, rows)[2].sum()
    with pytest.raises(UsageError, match="unknown quantile"):
        Model.fit("exfecam", data=digits_npz, unknown_quantile=0)


# -- learn of a new domain ---------------------------------------------------------------


def _domain_state(model: Model, domain: str) -> dict[str, np.ndarray]:
    from clfusion.core.strategy import parse_state

    return parse_state(model.strategy.state_arrays())[0][domain]


def test_learn_new_domain_of_features_equals_one_fit(digits_npz, tmp_path):
    pixels = _npz_rows(digits_npz, tmp_path / "a.npz", lambda a: a["domain"] == "pixels")
    voice = _npz_rows(digits_npz, tmp_path / "b.npz", lambda a: a["domain"] == "voice")
    model = Model.fit("exfecam", data=pixels)
    before = _domain_state(model, "pixels")
    model.save(tmp_path / "m")
    assert main(["learn", "--model", str(tmp_path / "m"), "--data", str(voice)]) == 0
    learned = Model.load(tmp_path / "m")
    assert list(learned.domains) == ["pixels", "voice"]
    once = Model.fit("exfecam", data=digits_npz)
    np.testing.assert_allclose(_scores(learned, digits_npz), _scores(once, digits_npz), rtol=1e-6)
    after = _domain_state(learned, "pixels")
    assert sorted(after) == sorted(before)
    for name, value in before.items():
        np.testing.assert_array_equal(after[name], value)


@pytest.fixture(scope="module")
def vision_only(fitted, tmp_path_factory):
    """A model fitted on the vision rows of :func:`fitted`'s data (its extractor cached)."""
    root = tmp_path_factory.mktemp("vision")
    train = _subset(root / "train", KNOWN, ("pretrain", "train"), domains=("vision",))
    model = Model.fit("exfecam", data=train, pretrain_protocol="shared", cache=root / "cache")
    return model.save(root / "model"), root / "cache"


def test_learn_new_domain_pretrains_it_and_keeps_the_old_one(vision_only, fitted, tmp_path):
    path, cache = vision_only
    _, _, test = fitted
    model = Model.load(path)
    before = _domain_state(model, "vision")
    audio = _subset(tmp_path / "audio", KNOWN, ("pretrain", "train"), domains=("audio",))
    info = model.learn(audio, cache=cache)
    assert list(info["domains"]) == ["audio"] and info["domains"]["audio"]["rows"] == 30
    loaded = Model.load(model.save(tmp_path / "m"))
    assert list(loaded.domains) == ["vision", "audio"] and loaded.pretrain_protocol == "shared"
    assert loaded.domains["audio"].extractor.blocks is not None
    records = loaded.predict(test)
    for domain in ("vision", "audio"):
        known = [r for r in records if r["domain"] == domain and r["label"] in KNOWN]
        assert np.mean([r["prediction"] == r["label"] for r in known]) > 0.8, domain
    after = _domain_state(loaded, "vision")
    assert sorted(after) == sorted(before)
    for name, value in before.items():
        np.testing.assert_array_equal(after[name], value)
    again = Model.load(path).calibration["vision"]
    assert sorted(loaded.calibration["vision"]) == sorted(again)
    assert all(np.array_equal(v, again[c]) for c, v in loaded.calibration["vision"].items())


def test_learn_new_domain_without_pretrain_rows_is_one_line(vision_only, tmp_path, capsys):
    from clfusion.core.errors import DataError

    path, _ = vision_only
    audio = _subset(tmp_path / "audio", KNOWN, ("train",), domains=("audio",))
    assert main(["learn", "--model", str(path), "--data", str(audio)]) == 1
    err = capsys.readouterr().err.strip()
    assert "'audio' is new to the model" in err and "split=pretrain" in err and "\n" not in err
    model = Model.load(path)
    model.pretrain_protocol = "disjoint"
    with pytest.raises(DataError, match="at least two classes the model has not learned"):
        model.learn(audio)
    both = _subset(tmp_path / "both", KNOWN, ("pretrain", "train"), domains=("audio",))
    with pytest.raises(DataError, match="may not pre-train on 0, 1, 2"):
        model.learn(both)
    assert list(model.domains) == ["vision"]


def test_a_group_missing_one_modality_is_fused_from_the_others(fitted, tmp_path):
    """Rows of one object seen by both sensors share a group; one object lost its audio rows.
    Its fused prediction is then its vision rows' own, and no row is refused."""
    model, _, test = fitted
    rows = list(csv.DictReader((test / "manifest.csv").read_text().splitlines()))
    seen: dict[tuple[str, str], int] = {}
    for r in rows:
        k = seen[(r["domain"], r["label"])] = seen.get((r["domain"], r["label"]), -1) + 1
        r["group"] = f"obj{r['label']}-{k}"
    lonely = "obj0-0"
    rows = [r for r in rows if not (r["group"] == lonely and r["domain"] == "audio")]
    folder = tmp_path / "paired"
    folder.mkdir()
    for r in rows:
        (folder / r["path"]).parent.mkdir(parents=True, exist_ok=True)
        os.symlink((test / r["path"]).resolve(), folder / r["path"])
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    out = model.predict(folder)
    assert len(out) == len(rows)
    [alone] = [r for r in out if r["group"] == lonely]
    assert alone["domain"] == "vision" and alone["fused"] == alone["prediction"]
    both = [r for r in out if r["group"] == "obj1-0"]
    assert {r["domain"] for r in both} == {"vision", "audio"}
    assert len({r["fused"] for r in both}) == 1  # one observation, one fused answer


def test_predict_a_folder_of_one_modality_without_manifest(fitted, tmp_path):
    """``--domain``: every image in a plain folder is predicted as the manifest row would be."""
    model, path, test = fitted
    plain = tmp_path / "camera"
    plain.mkdir()
    rows = [r for r in csv.DictReader((test / "manifest.csv").read_text().splitlines())]
    vision = [r for r in rows if r["domain"] == "vision"]
    for r in vision:
        os.symlink((test / r["path"]).resolve(), plain / Path(r["path"]).name)
    by_manifest = {Path(r["path"]).name: r for r in model.predict(test) if r["domain"] == "vision"}
    done = _run_cli("predict", "--model", str(path), "--data", str(plain), "--domain", "vision")
    assert done.returncode == 0, done.stderr
    got = list(csv.DictReader(done.stdout.splitlines()))
    assert len(got) == len(vision)
    for r in got:
        assert r["label"] == "" and r["prediction"] == by_manifest[r["path"]]["prediction"]
    bad = _run_cli("predict", "--model", str(path), "--data", str(plain), "--domain", "sonar")
    assert bad.returncode == 1 and "not in the model" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_audio_arrays_take_their_sample_rate(fitted):
    """16 kHz waveforms of the test rows, given with their rate, are resampled to the audio
    modality's 8 kHz and predicted as the files are; without a rate they are refused."""
    import librosa

    model, _, test = fitted
    audio = registry.lookup("modalities", "audio")
    rows = [r for r in csv.DictReader((test / "manifest.csv").open()) if r["domain"] == "audio"]
    rows = [r for r in rows if r["label"] in KNOWN]
    waves = [audio.load(test / r["path"]) for r in rows]
    fast = [librosa.resample(w, orig_sr=8000, target_sr=16000) for w in waves]
    truth = np.array([r["label"] for r in rows])
    files = model.predict(waves, "audio", sample_rate=8000)
    again = model.predict(fast, "audio", sample_rate=16000)
    assert (
        np.mean(again == files) >= 0.9
        and model.score(fast, truth, "audio", sample_rate=16000) >= 0.6
    )
    with pytest.raises(
        UsageError, match=r"domain 'audio': audio waveforms need their sample rate"
    ) as err:
        model.predict(fast, "audio")
    assert "\n" not in str(err.value)
