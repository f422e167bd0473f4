"""tools/unknown_score_study.py: the blocks it slices, the candidates it fits and its
class-held-out check, on synthetic features whose answer is known."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "unknown_score_study.py"
spec = importlib.util.spec_from_file_location("unknown_score_study", TOOL)
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)

#: three blocks of widths 2, 3 and 4, earliest first: the last-k widths are 4, 7, 9
WIDTHS = np.array([4, 7, 9])


def test_blocks_are_sliced_from_the_last():
    X = np.arange(9.0)[None, :]  # columns 0-1 block -3, 2-4 block -2, 5-8 block -1
    assert study._block(X, WIDTHS, 0).tolist() == [[5, 6, 7, 8]]
    assert study._block(X, WIDTHS, 1).tolist() == [[2, 3, 4]]
    assert study._block(X, WIDTHS, 2).tolist() == [[0, 1]]
    assert study._tail(X, WIDTHS, 2).tolist() == [[2, 3, 4, 5, 6, 7, 8]]


def _clusters(rng, n: int, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.repeat(np.arange(len(centres)), n)
    return np.abs(centres[y] + 0.3 * rng.standard_normal((len(y), centres.shape[1]))), y


@pytest.mark.parametrize("name", ["exfecam-k2", "sum-z-k3", "exfecam-l2-kall", "tied-l2-k3"])
def test_every_candidate_scores_far_rows_below_known_ones(name):
    rng = np.random.default_rng(0)
    centres = 4.0 * rng.random((4, 9))
    X, y = _clusters(rng, 30, centres[:3])
    test, test_y = _clusters(rng, 10, centres[:3])
    far, _ = _clusters(rng, 10, centres[3:])
    score = study.candidate(name, WIDTHS)(X, y)
    S = score(test)
    assert S.shape == (30, 3)
    assert np.mean(S.argmax(1) == test_y) > 0.9
    assert study._auroc(S, score(far)) > 0.9
    assert study.class_held_out(study.candidate(name, WIDTHS), X, y) > 0.9


def test_the_check_sees_no_difference_between_classes_it_cannot_tell_apart():
    rng = np.random.default_rng(1)
    X = np.abs(rng.standard_normal((90, 9)))
    y = np.repeat(np.arange(3), 30)  # three labels of one cloud: a class removed looks known
    assert study.class_held_out(study.candidate("exfecam-k1", WIDTHS), X, y) < 0.7


def test_the_candidates_span_every_block_and_an_unknown_one_is_refused():
    assert study.names(WIDTHS)[:3] == ["exfecam-k1", "exfecam-k2", "exfecam-k3"]
    assert "sum-z-k3" in study.names(WIDTHS)
    with pytest.raises(ValueError, match="unknown candidate"):
        study.candidate("energy-k2", WIDTHS)
