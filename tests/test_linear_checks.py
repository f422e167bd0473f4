"""Checks over names are linear (issue 35 item 6): the duplicate-class check counted each name
with ``classes.count`` (40,001 names took 29 s, and the 16 MB JSON cap allows hours); the
manifest header's duplicate-column check and the class unions of ``merge`` and ``learn`` had
the same shape. Each is timed on inputs a quadratic check would take minutes over."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from clfusion.core.errors import DataError
from clfusion.model.merging import _union_classes
from clfusion.model.reading import check_description

#: names in each timed input: a quadratic check would do 4e10 comparisons
N = 200_000


def _timed(call, *args):
    started = time.perf_counter()
    result = call(*args)
    return result, time.perf_counter() - started


def test_duplicate_class_names_are_found_in_linear_time():
    classes = [f"c{i}" for i in range(N)] + ["c7", "c99"]
    info = {"classes": classes, "strategy": {"name": "exfecam"}, "domains": []}
    started = time.perf_counter()
    with pytest.raises(DataError, match=r"\['c7', 'c99'\] appear twice"):
        check_description(info, Path("model.json"))
    assert time.perf_counter() - started < 2.0
    unique = {**info, "classes": classes[:N]}
    assert _timed(check_description, unique, Path("model.json"))[1] < 2.0


def test_a_manifest_header_of_many_columns_is_checked_in_linear_time(tmp_path):
    from clfusion.experiment.data import read_manifest

    header = ["path", "label", "modality", "split", *(f"x{i}" for i in range(N)), "x5"]
    (tmp_path / "manifest.csv").write_text(",".join(header) + "\na.npy,0,features,train\n")
    started = time.perf_counter()
    with pytest.raises(DataError, match="column 'x5' appears twice"):
        read_manifest(tmp_path / "manifest.csv")
    assert time.perf_counter() - started < 3.0


def test_merging_class_lists_is_linear():
    merged = SimpleNamespace(classes=[f"c{i}" for i in range(N)])
    other = SimpleNamespace(classes=[f"c{i}" for i in range(N // 2, N + N // 2)])
    index, seconds = _timed(_union_classes, merged, other)
    assert seconds < 2.0 and len(merged.classes) == N + N // 2
    assert index[0] == N // 2 and index[N - 1] == N + N // 2 - 1
