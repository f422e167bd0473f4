"""Convert the iCub Grasp Dataset into the compact form vendored in ``benchmarks/data/icub_grasp``.

The ``icub-grasp`` benchmark must run on a fresh machine that cannot read ``shared/data``, and
the dataset's copyright allows redistribution as long as it is kept intact. The 250 text files
(7 lines per time step) become one ``icub_grasp.npz`` with the series of every grasp
concatenated and a per-grasp step count, because a NumPy archive cannot hold ragged arrays
without pickle. The authors' ``README.txt`` is copied unchanged beside it.

Every value is checked to survive float32 exactly (the files hold at most 6 significant
digits), so the archive is a lossless copy of the numbers. All 11 objects are kept, including
``full_coke`` (flagged unreliable by the authors): the benchmark, not the archive, decides to
drop it. Running the script again rewrites the same bytes.

Usage::

    python tools/vendor_icub_grasp.py [--shared ../shared/data] [--out benchmarks/data/icub_grasp]
"""

from __future__ import annotations

import argparse
import io
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np

from clfusion.core.files import atomic_write

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SHARED = ROOT.parent / "shared" / "data"
DEFAULT_OUT = ROOT / "benchmarks" / "data" / "icub_grasp"

#: values on each of the 7 lines of one time step (README.txt, "Line Number and Explanation")
LINE_WIDTHS = (9, 5, 12, 12, 12, 12, 12)
FINGERS = ("thumb", "index", "middle", "ring", "little")
_NAME = re.compile(r"^(?P<object>[a-z_]+?)_(?P<trial>\d+)\.txt$")

FORMAT_TEXT = """\
# iCub Grasp Dataset, compact form

`README.txt` is the authors' file, unchanged: it holds the copyright (Harold Soh, 2012), the
terms (free use and redistribution with the copyright kept) and the papers to cite.

`icub_grasp.npz` holds the numbers of all {n_files} files of `iCubGraspDataset/` (every object,
`full_coke` included), converted by `tools/vendor_icub_grasp.py` from the project's
`shared/data/icub_grasp`. Values are stored as float32, which represents every value of the
text files exactly (at most 6 significant digits; the script checks each one). Open it with
`numpy.load(path, allow_pickle=False)`.

| array | shape | meaning |
|---|---|---|
| `object` | N | object name from the file name (`blue_bear`, `none`, ...) |
| `trial` | N | trial number from the file name (`blue_bear_8.txt` -> 8) |
| `steps` | N | time steps of the grasp (the file's 7-line blocks) |
| `encoders` | S x 9 | line 1: encoders of the iCub hand joints 7-15 |
| `finger_max` | S x 5 | line 2: max(255 - tactile reading) per finger |
| `taxels` | S x 60 | lines 3-7: 12 taxels each of thumb, index, middle, ring, little |

N = {n_files} grasps, S = {n_steps} time steps in all; grasp i's rows are
`sum(steps[:i])` to `sum(steps[:i+1])`, in time order. Grasps are ordered by object name, then
trial number. The leading `-10000` line of each file is dropped, as `README.txt` allows.

Per object: {per_object}.
"""


def parse_file(path: Path) -> np.ndarray:
    """One grasp file as a ``(steps, 74)`` float32 array (9 + 5 + 60 values per step).

    Raises ``ValueError`` naming the file and line for anything that does not follow the
    documented layout, so a damaged source never becomes a silently wrong archive.
    """
    lines = [ln.strip() for ln in path.read_text(encoding="ascii").splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    if not lines or lines[0] != "-10000":
        raise ValueError(f"{path}: line 1 is not -10000")
    body = lines[1:]
    if len(body) % len(LINE_WIDTHS):
        raise ValueError(f"{path}: {len(body)} lines after the first, not a multiple of 7")
    rows = []
    for start in range(0, len(body), len(LINE_WIDTHS)):
        values: list[float] = []
        for offset, width in enumerate(LINE_WIDTHS):
            number = start + offset + 2
            tokens = body[start + offset].split()
            if len(tokens) != width:
                raise ValueError(f"{path} line {number}: {len(tokens)} values, expected {width}")
            for token in tokens:
                value = float(token)
                if float(np.format_float_positional(np.float32(value), unique=True)) != value:
                    raise ValueError(f"{path} line {number}: {token} does not fit float32")
                values.append(value)
        rows.append(values)
    return np.array(rows, dtype=np.float32)


def convert(shared: Path, out: Path) -> None:
    src = shared / "icub_grasp"
    files = []
    for path in (src / "iCubGraspDataset").iterdir():
        match = _NAME.match(path.name)
        if match is None:
            raise ValueError(f"{path}: unexpected file name")
        files.append((match["object"], int(match["trial"]), path))
    files.sort()
    series = [parse_file(path) for _, _, path in files]
    data = np.concatenate(series)
    arrays = {
        "object": np.array([obj for obj, _, _ in files]),
        "trial": np.array([trial for _, trial, _ in files], dtype=np.int64),
        "steps": np.array([len(s) for s in series], dtype=np.int64),
        "encoders": data[:, :9],
        "finger_max": data[:, 9:14],
        "taxels": data[:, 14:],
    }

    def write_npz(tmp: Path) -> None:
        # a zip written through ZipFile with a fixed timestamp: re-running gives the same bytes
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for key, value in arrays.items():
                buffer = io.BytesIO()
                np.lib.format.write_array(buffer, np.ascontiguousarray(value), allow_pickle=False)
                info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                archive.writestr(info, buffer.getvalue())

    atomic_write(out / "icub_grasp.npz", write_npz)
    shutil.copyfile(src / "README.txt", out / "README.txt")
    objects, counts = np.unique(arrays["object"], return_counts=True)
    per_object = ", ".join(f"`{o}` {c}" for o, c in zip(objects, counts, strict=True))
    (out / "FORMAT.md").write_text(
        FORMAT_TEXT.format(n_files=len(files), n_steps=len(data), per_object=per_object)
    )
    print(f"wrote {out / 'icub_grasp.npz'}: {len(files)} grasps, {len(data)} time steps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--shared", type=Path, default=DEFAULT_SHARED)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    convert(args.shared, args.out)


if __name__ == "__main__":
    main()
