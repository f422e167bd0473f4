"""exFeCAM's edges that its other tests leave alone, each checked against a value worked out by
hand (written to kill what mutmut found surviving in ``strategies/exfecam.py`` and the
``strategies/common`` modules it uses: ``pooling``, ``estimates``, ``holdout``)."""

from __future__ import annotations

import pytest
from clfusion_strategies.common.pooling import pool_weight


@pytest.mark.parametrize(
    ("n", "pool_dof", "pool", "want"),
    [
        (5, 0, None, 0.0),  # no pooled scatter in the domain: the class keeps its own
        (5, 0, 0.25, 0.0),  # ... even with a fixed pool
        (5, -1, None, 0.0),
        (1, 4, None, 1.0),  # a class of one row has no covariance of its own
        (0, 4, 0.25, 1.0),
        (2, 1, None, 3 / 4),  # the rule d / (d + n - 1), d = 3: two rows are enough for it
        (5, 4, None, 3 / 7),
        (5, 4, 0.25, 0.25),  # a fixed pool where given
        (2, 4, 0.0, 0.0),
    ],
)
def test_pool_weight_by_hand(n, pool_dof, pool, want):
    got = pool_weight(n, pool_dof, 3, pool)
    assert isinstance(got, float) and got == pytest.approx(want, abs=1e-15)
