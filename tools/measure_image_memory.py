"""Peak memory of decoding one large image with the vision modality, each case in a fresh
process, as stated in ``docs/data.md`` (Images and videos):

    python tools/measure_image_memory.py

Cases: a 16000x16000 PNG (256 megapixels, over the default limit: refused from its header;
``full`` is what the modality did before the limit), a
6000x6000 PNG and JPEG (36 megapixels, under it) through ``VisionModality.load`` (JPEG: decoded
at 1/8 scale by libjpeg) and decoded at full size with ``cv2.imdecode(IMREAD_UNCHANGED)``, and a
baseline process that only imports cv2 and numpy and reads the file's bytes.

The peak is the child's ``VmHWM`` (Linux, ``/proc/self/status``): what OpenCV allocates is not
seen by tracemalloc, and ``ru_maxrss`` keeps the parent's peak across ``fork`` and ``exec``
(this script held a 768 MB image a moment before), so it would report that instead.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

CASE = r"""
import sys, time
import cv2, numpy as np
how, path = sys.argv[1], sys.argv[2]
data = np.fromfile(path, dtype=np.uint8)
start = time.perf_counter()
outcome = "read"
if how == "full":
    outcome = str(cv2.imdecode(data, cv2.IMREAD_UNCHANGED).shape)
elif how == "modality":
    from clfusion.core.errors import DataError
    from clfusion_modalities.vision import VisionModality
    try:
        outcome = str(VisionModality().load(path).shape)
    except DataError as exc:
        outcome = "refused: " + str(exc)
took = time.perf_counter() - start
status = open("/proc/self/status").read().split("VmHWM:")[1]
print(int(status.split()[0]) / 1024, took, outcome, sep="\t")
"""


def _image(side: int, folder: Path, ext: str) -> Path:
    """A ``side`` x ``side`` colour image, mostly flat (so the PNG is a few MB), with a
    gradient band and a few shapes so it is not trivially constant."""
    import cv2
    import numpy as np

    image = np.full((side, side, 3), 200, dtype=np.uint8)
    image[: side // 8] = np.linspace(0, 255, side, dtype=np.uint8)[None, :, None]
    cv2.circle(image, (side // 2, side // 2), side // 4, (30, 90, 160), -1)
    path = folder / f"{side}{ext}"
    assert cv2.imwrite(str(path), image)
    return path


def measure(how: str, path: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CASE, how, str(path)], capture_output=True, text=True, check=True
    ).stdout.strip()
    rss, took, outcome = out.split("\t")
    return {
        "case": how,
        "file": path.name,
        "MB": path.stat().st_size / 1e6,
        "peak_rss_MiB": round(float(rss)),
        "seconds": round(float(took), 3),
        "outcome": outcome,
    }


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        huge = _image(16000, folder, ".png")
        rows = [measure(how, huge) for how in ("read", "modality", "full")]
        for ext in (".png", ".jpg"):
            big = _image(6000, folder, ext)
            rows += [measure(how, big) for how in ("read", "modality", "full")]
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    main()
