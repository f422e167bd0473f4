"""Which of the windows ``ros learn`` recorded under one label are not grasps of it.

A slipped or failed grasp (the finger closed on nothing, the object fell) is recorded under
the label like the others; learned, it would widen the class until it covers what it is not.
Among the label's own windows it stands apart: per domain, each window is summarised by the
mean of its feature rows, and its distance to the coordinate-wise median of the windows'
summaries is compared with the other windows' distances by the modified z-score of Iglewicz
and Hoaglin, ``0.6745 (d - median(d)) / MAD(d)`` (the median absolute deviation, robust to
the outliers it looks for). A window whose score exceeds :data:`CUT` in any domain is left out.
The cut is 5, not Iglewicz and Hoaglin's 3.5: with the handful of windows ``ros learn``
records, the MAD is itself noisy, and on iCub grasps (``perf/ros_outliers.py``, six windows a
label) 3.5 left out 5 of 96 good windows of clean sets, 5 left out 2, and both left out
every one of 16 failed grasps put among them.
Too few windows say nothing about what is usual: with fewer than :data:`LEAST` in a domain,
none is left out there; and at most a third of the windows is ever left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: the cut on the modified z-score (module docstring)
CUT = 5.0
#: windows a domain needs before any is judged an outlier
LEAST = 5
#: 0.6745 makes the MAD of a normal sample estimate its standard deviation
NORMAL = 0.6745


def modified_z(values: np.ndarray) -> np.ndarray:
    """``0.6745 (x - median) / MAD``; where the MAD is 0 (more than half the values equal),
    the mean absolute deviation times 1.2533 stands in (their ratio for a normal sample);
    all zeros when every value is the median."""
    med = np.median(values)
    dev = np.abs(values - med)
    mad = np.median(dev)
    if mad > 0:
        return NORMAL * (values - med) / mad
    mean_dev = dev.mean()
    if mean_dev == 0:
        return np.zeros_like(values)
    return (values - med) / (1.2533 * mean_dev)


def outlier_windows(windows: list[Any], domains: list[str]) -> set[int]:
    """Indices (into ``windows``) of the windows to leave out: see the module docstring.
    A window's ``features`` are its domains' feature rows (``predict_window`` sets them)."""
    worst = np.full(len(windows), -np.inf)
    for name in domains:
        have = [i for i, w in enumerate(windows) if len(w.features.get(name, ()))]
        if len(have) < LEAST:
            continue
        means = np.stack([np.asarray(windows[i].features[name], np.float64).mean(0) for i in have])
        dist = np.linalg.norm(means - np.median(means, axis=0), axis=1)
        worst[have] = np.maximum(worst[have], modified_z(dist))
    flagged = [int(i) for i in np.argsort(-worst) if worst[i] > CUT]
    return set(flagged[: len(windows) // 3])
