"""Declared capabilities of plugins, read through one accessor.

A capability is a tag a plugin class declares as a boolean class attribute named after it
(``fuses_domains = True`` on a strategy, ``trainable = False`` on a modality). The core never
reads such an attribute itself: it asks :func:`has`, which knows every tag, the kind of
plugin that declares it and its default, so a plugin that leaves a tag out gets the
documented default and a misspelled tag in the core is an error, not a silent ``False``.
The tags are listed in :data:`TAGS` and in ``docs/plugins.md`` ("Capabilities").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Tag:
    """One capability: which plugins declare it, its default and what it changes."""

    kind: str
    default: bool
    meaning: str


TAGS: dict[str, Tag] = {
    "fuses_domains": Tag(
        "strategy",
        False,
        "learns from observations of all domains paired into one row (docs/strategies.md)",
    ),
    "uses_inputs": Tag(
        "strategy",
        False,
        "learns from the prepared inputs and the pre-trained extractors, not frozen features",
    ),
    "trainable": Tag(
        "modality",
        True,
        "build_network returns a network to pre-train (False: no pre-training rows carved; an "
        "identity extractor, or a pretrained one)",
    ),
    "pretrained": Tag(
        "modality",
        False,
        "build_network's blocks are frozen with the modality's own pretrained weights "
        "(load_pretrained), never pre-trained here; declared with trainable = False, so no "
        "pre-training rows are carved",
    ),
    "takes_readings": Tag(
        "modality",
        False,
        "a raw sample is a (steps, channels) series of numeric readings: over ROS each "
        "message is one reading and a window's readings are one sample (tactile)",
    ),
    "takes_frames": Tag(
        "modality",
        False,
        "a raw sample is one image: over ROS each message is one frame and one sample (vision)",
    ),
    "takes_waveform": Tag(
        "modality",
        False,
        "a raw sample is a 1-D waveform at the modality's sample_rate (Hz): over ROS each "
        "message is a chunk of samples at a declared rate, and a window's chunks, joined and "
        "brought to sample_rate by the modality's resample(wave, rate), are one sample (audio)",
    ),
    "needs_data": Tag("benchmark", False, "reads --data DIR (a bring-your-own folder)"),
}


def has(plugin: Any, tag: str) -> bool:
    """Whether ``plugin`` (a plugin class or instance) declares ``tag``; its default where it
    does not say. An unknown tag is a ``KeyError``: the core asks only for tags of
    :data:`TAGS`."""
    return bool(getattr(plugin, tag, TAGS[tag].default))


def declared(plugin: Any, kind: str) -> list[str]:
    """The tags of ``kind`` (``strategy``, ``modality``, ``benchmark``) ``plugin`` has."""
    return [name for name, tag in TAGS.items() if tag.kind == kind and has(plugin, name)]
