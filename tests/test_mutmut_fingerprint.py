"""What mutation testing of ``clfusion/experiment/fingerprint.py`` found untested
(docs/reliability.md, "Mutation testing"): each refusal's exact phrase, a damaged record, a
sample's content by kind and the digest's width. Every expected value is written out by hand or
computed with :mod:`hashlib` and :func:`os.stat`."""

from __future__ import annotations

import copy
import hashlib
import os

import numpy as np

from clfusion.core.source import DomainData, Source
from clfusion.experiment.fingerprint import _content, _digest, difference, source_fingerprint


def _source(labels=(0, 0, 1, 1), classes=("a", "b"), groups=None, splits=None, name="d"):
    n = len(labels)
    items = [np.full(3, i, dtype=np.float32) for i in range(n)]
    origins = [f"manifest.csv row {i + 2}" for i in range(n)]
    groups, splits = list(groups or [""] * n), list(splits or ["train"] * n)
    dom = DomainData(name, "features", items, np.array(labels), groups, splits, origins)
    return Source("s", list(classes), [dom])


def _refusal(saved: dict, source: Source) -> str | None:
    return difference(saved, source_fingerprint(source), source)


def test_the_same_data_agrees_and_each_column_names_its_row():
    saved = source_fingerprint(_source())
    assert _refusal(saved, _source()) is None
    regrouped = _source(groups=["", "", "g", ""])
    assert _refusal(saved, regrouped) == "the group of manifest.csv row 4 in domain 'd' changed"
    resplit = _source(splits=["train", "test", "train", "train"])
    assert _refusal(saved, resplit) == "the split of manifest.csv row 3 in domain 'd' changed"
    moved = _source()
    moved.domains[0].origins[0] = "other.csv row 2"
    assert _refusal(saved, moved) == "the origin of other.csv row 2 in domain 'd' changed"


def test_schema_version_and_source_are_named_with_both_values():
    now = source_fingerprint(_source())
    assert difference({**now, "schema": 99}, now, _source()) == (
        "its layout (schema 99) is not this clfusion's (schema 1)"
    )
    assert difference(["not", "a", "record"], now, _source()) == (
        "its layout (schema None) is not this clfusion's (schema 1)"
    )
    old = {**now, "clfusion": "0.0.1"}
    assert difference(old, now, _source()) == (
        f"it was written by clfusion 0.0.1, this is {now['clfusion']}"
    )
    assert difference({**now, "source": "t"}, now, _source()) == (
        "it learned from 't', this run reads 's'"
    )


def test_domains_and_classes_changes_list_what_went_and_came():
    saved = source_fingerprint(_source(name="e"))
    assert _refusal(saved, _source()) == "the data's domains changed (gone: e; new: d)"
    assert _refusal({**saved, "domains": "junk"}, _source()) == (
        "the data's domains changed (new: d)"
    )
    four = ("a", "b", "c", "d")
    saved = source_fingerprint(_source(labels=(0, 0, 0, 0), classes=four))
    grown = _source(labels=(0, 0, 0, 0), classes=(*four, "e"))
    assert _refusal(saved, grown) == "the data's classes changed (new: e)"
    assert _refusal(saved, _source(labels=(0, 0, 0, 0), classes=(*four, "e", "f"))) == (
        "the data's classes changed (new: e, f)"
    )
    assert _refusal(saved, _source(labels=(0, 0, 0, 0), classes=("a", "b"))) == (
        "the data's classes changed (gone: c, d)"
    )
    swapped = _source(labels=(0, 0, 0, 0), classes=("a", "b", "d", "c"))
    assert _refusal(saved, swapped) == (
        "the data's classes changed (was a, b, c, d; now a, b, d, c)"
    )


def test_a_modality_change_names_both_modalities():
    saved = source_fingerprint(_source())
    saved["domains"]["d"]["modality"] = "image"
    assert _refusal(saved, _source()) == ("domain 'd' is of modality 'features', was 'image'")


def test_a_damaged_record_is_read_as_missing_fields_not_a_crash():
    saved = source_fingerprint(_source())
    damaged = copy.deepcopy(saved)
    damaged["domains"]["d"]["digests"] = "junk"
    damaged["domains"]["d"]["rows"] = "junk"
    # no column digest on record: the first field differs from its first row
    assert _refusal(damaged, _source()) == (
        "the origin of manifest.csv row 2 in domain 'd' changed"
    )
    # a column digest that differs while every row digest agrees: row 0 is named
    tampered = copy.deepcopy(saved)
    tampered["domains"]["d"]["digests"]["group"] = "0" * 32
    assert _refusal(tampered, _source()) == (
        "the group of manifest.csv row 2 in domain 'd' changed"
    )


def test_a_label_change_names_the_old_class_or_its_index_where_the_record_lacks_it():
    saved = source_fingerprint(_source())
    relabel = _source(labels=(1, 0, 1, 1))
    assert _refusal(saved, relabel) == (
        "the label of manifest.csv row 2 changed (was 'a', now 'b')"
    )
    no_labels = copy.deepcopy(saved)
    no_labels["domains"]["d"]["labels"] = "junk"
    no_labels["classes"] = "junk"
    assert _refusal(no_labels, relabel) == (
        "the label of manifest.csv row 2 changed (was None, now 'b')"
    )
    short = copy.deepcopy(saved)
    short["domains"]["d"]["labels"] = []
    assert _refusal(short, relabel) == (
        "the label of manifest.csv row 2 changed (was None, now 'b')"
    )
    out_of_range = copy.deepcopy(saved)
    out_of_range["domains"]["d"]["labels"] = [2, 0, 1, 1]  # 2 classes: index 2 names none
    assert _refusal(out_of_range, relabel) == (
        "the label of manifest.csv row 2 changed (was 2, now 'b')"
    )
    no_classes = copy.deepcopy(saved)
    no_classes["classes"] = "ab"
    assert _refusal(no_classes, relabel) == (
        "the label of manifest.csv row 2 changed (was 0, now 'b')"
    )


def test_content_of_a_file_a_missing_file_and_another_object(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(b"12345")
    st = os.stat(path)
    assert _content(path) == f"a.png:5:{st.st_mtime_ns}"
    assert _content(str(tmp_path / "gone.png")) == f"{tmp_path / 'gone.png'}:missing"
    assert _content(("clip", 3)) == "('clip', 3)"


def test_digest_is_16_byte_blake2b_and_keeps_undecodable_file_names():
    assert _digest("abc") == hashlib.blake2b(b"abc", digest_size=16).hexdigest()
    assert len(_digest(b"abc")) == 32
    # a file name of bytes that are not UTF-8, as os.listdir gives it on Linux
    assert _digest("row \udcff") == hashlib.blake2b(b"row \xff", digest_size=16).hexdigest()
