"""The ``av-digits`` benchmark: the embedded default, real data that works on a fresh machine.

Handwritten digit images (MNIST) and spoken digits (FSDD) are two domains over the classes
0-9. Every image of the 5000-image MNIST subset and every FSDD recording is vendored in
``data/av_digits`` as an ordinary manifest folder, so the default goes through the same loader
and checks as a user's data; ``tools/vendor_av_digits.py`` made it and
``data/av_digits/LICENSE.md`` holds the licences and attribution.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from clfusion.core.hookspecs import hookimpl
from clfusion.core.source import Source
from clfusion.experiment.data import load_manifest, registered_modalities


def data_dir() -> Path:
    """The vendored manifest folder (a real directory: the package is installed unzipped)."""
    resource = files("clfusion_benchmarks") / "data" / "av_digits"
    if isinstance(resource, Path):
        return resource
    return Path(__file__).resolve().parent / "data" / "av_digits"


class AvDigitsBenchmark:
    """MNIST images (domain ``vision``) then FSDD recordings (domain ``audio``), digits 0-9."""

    name = "av-digits"
    description = (
        "real MNIST digit images then FSDD spoken digits (all 5000 and 3000, vendored, 0-9); "
        "by default 4 digits pre-train only and the other 6 form the stream (600 vision, 450 "
        "audio test rows); --pretrain shared: declared pre-training rows of all 10 digits, "
        "which stream in the paper's shape with --experiences 5 (2 classes each; 1000 vision, "
        "750 audio test rows)"
    )
    needs_data = False
    #: the benchmark a run uses when none is named (``clfusion bench`` with no --benchmark)
    default = True

    def build(self, data: Path | None) -> Source:
        """Load the vendored folder; ``data`` is unused (the splits are fixed in the manifest
        so every run sees the same stream samples)."""
        # registered_modalities() imports the plugin registry only now, never at module import:
        # this module is itself loaded by that registry.
        source = load_manifest(data_dir(), registered_modalities(), name=self.name)
        source.description = self.description
        return source


@hookimpl
def clfusion_benchmarks() -> list[AvDigitsBenchmark]:
    return [AvDigitsBenchmark()]
