"""The small saved model that the bundle checks (``tests/test_bundle_checks.py``) and the fuzzing
of ``Model.load`` (``tests/test_fuzz.py``) damage: one recipe, so both work on the same bundle."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def small_bundle(root: Path) -> tuple[Path, Path]:
    """An exfecam model (exact mode, three classes, two feature domains ``a`` and ``b`` of five
    features) fitted on ``root/small.npz`` and saved to ``root/good``: the bundle and the data."""
    from clfusion.model.model import Model

    rng = np.random.default_rng(0)
    n, d = 60, 5
    X = rng.normal(size=(2 * n, d)).astype(np.float32) + np.repeat(np.arange(6) % 3, 20)[:, None]
    data = root / "small.npz"
    np.savez(
        data,
        X=X,
        y=np.tile(np.repeat(np.arange(3), 20), 2),
        domain=np.array(["a"] * n + ["b"] * n),
        group=np.array([""] * (2 * n)),
        split=np.array(["train"] * (2 * n)),
    )
    Model.fit("exfecam", data=data, params={"mode": "exact"}).save(root / "good")
    return root / "good", data
