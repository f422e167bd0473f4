"""``fit --base MODEL``: a new model on a base model's extractors and preprocessing, so two
robots that fit separately on one base merge (tactile iCub grasps: real extractors, which two
plain fits would pre-train differently)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from realdata import icub_manifest

from clfusion import Model
from clfusion.cli.main import main
from clfusion.model.merging import extractor_digest

FIRST = ("blue_bear", "book", "lotion")
SECOND = ("empty_coke", "med_coke", "monkey_toy")


def _encoders(folder: Path, plan: dict) -> Path:
    """The grasps' joint encoders only (one small domain: the test is about extractors)."""
    icub_manifest(folder, plan)
    lines = (folder / "manifest.csv").read_text().splitlines()
    kept = [lines[0], *(ln for ln in lines[1:] if ln.endswith(",encoders"))]
    (folder / "manifest.csv").write_text("\n".join(kept) + "\n")
    return folder


def test_two_fits_on_one_base_merge_and_predict(tmp_path, capsys, monkeypatch, one_thread):
    monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / "cache"))
    a = _encoders(tmp_path / "a", {o: ("", range(1, 11)) for o in FIRST})
    b = _encoders(tmp_path / "b", {o: ("train", range(1, 9)) for o in SECOND})
    test = _encoders(tmp_path / "t", {o: ("test", range(15, 19)) for o in FIRST + SECOND})
    fit = ["fit", "--strategy", "exfecam", "--param", "layers=1", "--quiet"]
    assert main([*fit, "--data", str(a), "--out", str(tmp_path / "A")]) == 0
    argv = ["fit", "--base", str(tmp_path / "A"), "--data", str(b), "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "B")]) == 0  # the base's strategy and params
    A, B = Model.load(tmp_path / "A"), Model.load(tmp_path / "B")
    assert sorted(B.learned_classes) == sorted(SECOND) and type(B.strategy) is type(A.strategy)
    assert B.strategy.get_params() == A.strategy.get_params()
    for name, part in A.domains.items():  # the base's extractors, not pre-trained again
        assert extractor_digest(B.domains[name]) == extractor_digest(part)
    history = json.loads((tmp_path / "B" / "model.json").read_text())["history"]
    assert set(history[0]["base"]) == set(A.domains)
    capsys.readouterr()
    assert (
        main(["merge", str(tmp_path / "A"), str(tmp_path / "B"), "--out", str(tmp_path / "M")]) == 0
    )
    merged = Model.load(tmp_path / "M")
    assert sorted(merged.learned_classes) == sorted(FIRST + SECOND)
    records = merged.predict(test)
    fused = np.mean([r["fused"] == r["label"] for r in records])
    assert fused > 0.5  # chance among six objects is 1/6
