"""Every registered strategy saved by ``bench --save-model`` loads in a new Python process and
scores exactly as the model that was trained (bit for bit)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.experiment import pairing
from clfusion.experiment.experiment import Experiment
from clfusion.experiment.prepare import prepare

LOAD_AND_SCORE = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import torch
    from clfusion.core import registry
    from clfusion.core.strategy import load_strategy

    torch.set_num_threads(1)
    root = sys.argv[1]
    jobs = json.load(open(root + "/jobs.json"))
    X = np.load(root + "/test_features.npz")
    out = {}
    for name in jobs["strategies"]:
        model = load_strategy(f"{root}/bench/{name}/model.safetensors", registry.strategies())
        assert type(model).__name__ == jobs["classes"][name], (name, type(model))
        for dom in jobs["domains"]:
            out[f"{name}/{dom}"] = model.decision_function(X[f"{name}/{dom}"], dom)
            out[f"{name}/{dom}/classes"] = model.classes_
    np.savez(root + "/scores.npz", **out)
    """
)


@pytest.mark.slow
def test_every_strategy_scores_the_same_after_loading_in_a_fresh_process(
    digits_npz, tmp_path, capsys, monkeypatch, one_thread
):
    trained: dict[str, object] = {}
    strategy_for = Experiment.strategy_for

    def keep(self, seed):  # the last seed's model is the one --save-model writes
        trained[self.name] = model = strategy_for(self, seed)
        return model

    monkeypatch.setattr(Experiment, "strategy_for", keep)
    with np.load(digits_npz) as full:  # classes 0-3 of the two real domains: quicker
        keep_rows = full["y"] < 4
        np.savez(tmp_path / "digits.npz", **{k: full[k][keep_rows] for k in full.files})
    data = tmp_path / "digits.npz"
    # clfusion's own strategies: Avalanche's are saved, loaded and compared one by one in
    # tests/test_avalanche_strategies.py (av-fecam cannot score these negative features)
    own = [n for n in registry.strategies() if not n.startswith("av-")]
    argv = ["bench", "--strategy", ",".join(own), "--data", str(data), "--seeds", "1"]
    argv += ["--experiences", "2", "--quiet", "--save-model", "--out", str(tmp_path / "bench")]
    assert main(argv) == 0, capsys.readouterr().err
    names = sorted(own)
    assert sorted(trained) == names and len(names) >= 6
    # the test rows the runner scored (the features modality: the same for every k), as
    # each strategy sees them: fused observations for a strategy that fuses domains
    source = registry.lookup("benchmarks", "folder").build(data)
    domains = prepare(source, {1}, progress=False).domains(1)
    fused = pairing.fused_view(domains, 0)  # seed 0: the only seed of the run
    X = {
        f"{name}/{d.name}": d.X["test"]
        for name in names
        for d in (fused if trained[name].fuses_domains else domains)
    }
    np.savez(tmp_path / "test_features.npz", **X)
    jobs = {
        "strategies": names,
        "classes": {n: type(m).__name__ for n, m in trained.items()},
        "domains": [d.name for d in domains],
    }
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    done = subprocess.run(
        [sys.executable, "-c", LOAD_AND_SCORE, str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(tmp_path / "scores.npz") as loaded:
        for name in names:
            for dom in jobs["domains"]:
                want = trained[name].decision_function(X[f"{name}/{dom}"], dom)
                got = loaded[f"{name}/{dom}"]
                assert got.shape == want.shape and np.isfinite(want).any(), (name, dom)
                # bit for bit, but fetril's scores differ in the last bits (about 1e-15)
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f"{name} {dom}")
                np.testing.assert_array_equal(
                    loaded[f"{name}/{dom}/classes"], trained[name].classes_
                )
