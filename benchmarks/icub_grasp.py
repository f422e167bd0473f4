"""The ``icub-grasp`` benchmark: real grasps of an iCub humanoid hand, two tactile domains.

The iCub Grasp Dataset (Harold Soh, Yanyu Su and Yiannis Demiris, IROS 2012) holds 20 grasps
of each of nine everyday objects and of the empty hand ("none"), each grasp a short series
(4-24 time steps) of 9 joint encoders and 60 fingertip taxels (5 fingers x 12). The two sensor
kinds of one grasp are two domains of the same class-incremental problem, both with the
``tactile`` modality: ``encoders`` first (proprioception: how far the fingers closed), then
``taxels`` (touch: where and how hard they pressed).

Choices, and why:

* ``full_coke`` is dropped by default. Its authors write that "we had problems during data
  collection and this data should not be considered reliable"; keeping it would make one of
  eleven classes measure the recording fault rather than the learner. The ten classes are then
  the README's nine objects and "none" (``IcubGraspBenchmark(include_unreliable=True)`` keeps
  it as an eleventh class).
* Every trial file is kept, including the extra ``empty_coke_21`` and ``none_21``/``none_22``
  the archive holds beyond the README's "20 grasps each" (203 grasps in all): they are real
  grasps in the same format.
* The group of a grasp is its trial id (``blue_bear_8``), the same in both domains, so the
  runner's split carving keeps a grasp on one side in both domains and its fused accuracy
  treats the encoders and the taxels of one grasp as one observation.
* No rows are declared for pre-training: the runner carves 20% of the grasps per class (by
  group) for it and splits the rest 75/25 into train and test, identically in both domains
  (same rows in the same order, fixed split seed).
  The test split is small: under the default ``--pretrain disjoint`` 4 of the 10 classes
  pre-train and the other 6 leave 31 test grasps per domain (5-6 a class), so one grasp is
  3.2 points of a domain's accuracy; ``--pretrain shared`` leaves 41 (2.4 points). Differences
  of a few points between methods on this benchmark are within one or two grasps.

The numbers are vendored losslessly in ``data/icub_grasp/icub_grasp.npz`` (made by
``tools/vendor_icub_grasp.py``) beside the authors' ``README.txt``, whose copyright and
citation travel with it as its terms require.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import numpy as np

from clfusion.core.errors import DataError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.source import DomainData, Source
from clfusion.experiment.data import class_sort_key

ARCHIVE = "icub_grasp.npz"
#: objects whose recordings the dataset's authors flag as unreliable
UNRELIABLE = ("full_coke",)
#: (domain name, archive array, channels), in stream order
DOMAINS = (("encoders", "encoders", 9), ("taxels", "taxels", 60))


def data_dir() -> Path:
    """The vendored folder (a real directory: the package is installed unzipped)."""
    resource = files("clfusion_benchmarks") / "data" / "icub_grasp"
    if isinstance(resource, Path):
        return resource
    return Path(__file__).resolve().parent / "data" / "icub_grasp"


def load_grasps(path: Path | None = None) -> dict[str, np.ndarray]:
    """The archive's arrays, checked for consistency (a damaged copy fails here, by name)."""
    path = Path(path) if path is not None else data_dir() / ARCHIVE
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: cannot read the vendored iCub grasps ({exc})") from None
    need = {"object", "trial", "steps", *(key for _, key, _ in DOMAINS)}
    if not need <= set(arrays):
        raise DataError(f"{path}: missing arrays {', '.join(sorted(need - set(arrays)))}")
    total = int(arrays["steps"].sum())
    for _, key, width in DOMAINS:
        if arrays[key].shape != (total, width):
            raise DataError(
                f"{path}: {key!r} has shape {arrays[key].shape}, expected ({total}, {width})"
            )
    return arrays


class IcubGraspBenchmark:
    """iCub hand grasps of 9 objects and "none": joint ``encoders`` then fingertip ``taxels``."""

    name = "icub-grasp"
    description = (
        "real iCub hand grasps (vendored): 9 objects + none, 20 grasps each; domains encoders "
        "(9 joints) then taxels (60), tactile modality; full_coke (unreliable) dropped; a small "
        "test split: 31 test grasps per domain by default (one grasp is 3.2 points of "
        "accuracy; 41 with --pretrain shared), too few to rank close methods"
    )
    needs_data = False

    def __init__(self, include_unreliable: bool = False) -> None:
        self.include_unreliable = include_unreliable

    def build(self, data: Path | None) -> Source:
        """Load the vendored grasps; ``data`` is unused (the runner carves the splits with its
        fixed split seed, so every run sees the same stream samples)."""
        arrays = load_grasps()
        objects = [str(o) for o in arrays["object"]]
        keep = [i for i, o in enumerate(objects) if self.include_unreliable or o not in UNRELIABLE]
        classes = sorted({objects[i] for i in keep}, key=class_sort_key)
        index = {c: i for i, c in enumerate(classes)}
        bounds = np.concatenate([[0], np.cumsum(arrays["steps"])])
        trial_ids = [f"{objects[i]}_{int(arrays['trial'][i])}" for i in keep]
        labels = np.array([index[objects[i]] for i in keep], dtype=np.int64)
        domains = []
        for domain, key, _ in DOMAINS:
            series = arrays[key]
            domains.append(
                DomainData(
                    name=domain,
                    modality="tactile",
                    items=[series[bounds[i] : bounds[i + 1]] for i in keep],
                    labels=labels,
                    groups=np.array(trial_ids, dtype=object),
                    splits=np.array([""] * len(keep), dtype=object),
                    origins=[f"{ARCHIVE} grasp {t} ({domain})" for t in trial_ids],
                )
            )
        return Source(
            name=self.name,
            classes=classes,
            domains=domains,
            description=self.description,
        )


@hookimpl
def clfusion_benchmarks() -> list[IcubGraspBenchmark]:
    return [IcubGraspBenchmark()]
