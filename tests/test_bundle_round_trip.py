"""Every strategy a saved model supports (``exfecam``, ``fecam``, ``fetril``) round-trips
through its bundle into a *new* Python process and scores bit for bit as the model in memory.

Fast enough for the default selection: the two real domains of ``digits.npz`` are precomputed
feature vectors (the ``features`` modality), so nothing is pre-trained; one child process
loads all three bundles, so the interpreter and torch start once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from clfusion import Model
from clfusion.core import registry
from clfusion.model.model import BATCH

STRATEGIES = ("exfecam", "fecam", "fetril")
#: fecam's right test rows, stored: 100 of 120 digit images, 86 of 110 recordings
FECAM_RIGHT = {"pixels": 100, "voice": 86}

CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from clfusion import Model

    root = sys.argv[1]
    jobs = json.load(open(root + "/jobs.json"))
    with np.load(root + "/test.npz") as test:
        rows = {d: list(test[d]) for d in test.files}
    out = {}
    for name in jobs["strategies"]:
        model = Model.load(root + "/" + name)
        for domain, raws in rows.items():
            labels, best, unknown, scores = model.classify(domain, raws)
            out[f"{name}/{domain}/scores"] = scores
            out[f"{name}/{domain}/unknown"] = unknown
            out[f"{name}/{domain}/labels"] = np.array(labels)
    np.savez(root + "/child.npz", **out)
    """
)


def _test_rows(npz) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Each domain's test rows (an .npz has one width for all domains) and their labels."""
    with np.load(npz) as f:
        X, y, domain, split = f["X"], f["y"], f["domain"], f["split"]
    rows, labels = {}, {}
    for name in dict.fromkeys(domain):
        mine = (domain == name) & (split == "test")
        rows[str(name)] = X[mine]
        labels[str(name)] = y[mine]
    return rows, labels


@pytest.fixture(scope="module")
def saved(digits_npz, tmp_path_factory):
    """The three strategies fitted on the .npz and saved; the in-memory answers."""
    root = tmp_path_factory.mktemp("round_trip")
    test, truth = _test_rows(digits_npz)
    np.savez(root / "test.npz", **test)
    memory = {}
    for name in STRATEGIES:
        model = Model.fit(name, data=digits_npz)
        model.save(root / name)
        for domain, X in test.items():
            memory[name, domain] = model.classify(domain, list(X))
    (root / "jobs.json").write_text(json.dumps({"strategies": list(STRATEGIES)}))
    return root, memory, truth


def test_every_bundle_scores_the_same_in_a_fresh_process(saved):
    root, memory, _ = saved
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(root)],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr
    with np.load(root / "child.npz") as child:
        for (name, domain), (labels, _, unknown, scores) in memory.items():
            key = f"{name}/{domain}"
            np.testing.assert_array_equal(child[key + "/scores"], scores, err_msg=key)
            np.testing.assert_array_equal(child[key + "/unknown"], unknown, err_msg=key)
            assert list(child[key + "/labels"]) == labels, key


def _learned_directly(name: str, npz) -> dict[str, np.ndarray]:
    """The strategy itself (no Model, no bundle) fed each domain's train rows as a model
    learns them (domain by domain, class by class, in batches), its predictions on the test
    rows per domain."""
    with np.load(npz) as f:
        X, y, domain, split = f["X"], f["y"], f["domain"], f["split"]
    strategy = registry.strategies()[name].from_params({})
    for d in dict.fromkeys(domain):
        for c in np.unique(y[(domain == d) & (split == "train")]):
            rows = X[(domain == d) & (split == "train") & (y == c)]
            for b in range(0, len(rows), BATCH):
                strategy.partial_fit(rows[b : b + BATCH], np.full(len(rows[b : b + BATCH]), c), d)
        strategy.end_experience(d)
    return {str(d): strategy.predict(X[(domain == d) & (split == "test")], d) for d in set(domain)}


def test_the_round_trip_is_not_trivial(saved, digits_npz):
    """The compared answers are a working classifier's, not constants that any bundle (or
    none) would reproduce: each is what the strategy learned on its own predicts, fecam's
    accuracy is its stored value, and the strategies disagree somewhere."""
    _, memory, truth = saved
    for name in STRATEGIES:
        direct = _learned_directly(name, digits_npz)
        for domain in ("pixels", "voice"):
            labels = memory[name, domain][0]
            assert labels == [str(c) for c in direct[domain]], (name, domain)
            right = int(np.sum(np.array(labels) == truth[domain].astype(str)))
            if name == "fecam":  # fecam's defaults are fixed (exfecam's estimate may change)
                assert right == FECAM_RIGHT[domain], (domain, right)
    for domain in ("pixels", "voice"):
        a, b = memory["exfecam", domain][3], memory["fecam", domain][3]
        assert not np.array_equal(a, b), domain
