"""Start-up: ``clfusion --help`` and ``clfusion list`` import nothing they do not use.

Listing plugins loads every built-in strategy, modality, benchmark and report module, so each
of them must keep its heavy imports (torch, the audio and image decoders, plotting, SciPy's
and scikit-learn's numerics, Optuna; rospy and rosbags, used by the ``ros`` commands only)
inside the functions that need them. Checked in a fresh process, by module names rather than
by timing, so the test means the same on a busy machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

#: top-level packages neither command uses
HEAVY = (
    "torch",
    "torchvision",
    "librosa",
    "soundfile",
    "cv2",
    "matplotlib",
    "sklearn",
    "scipy",
    "optuna",
    "rospy",
    "rosbags",
)

PROBE = """
import contextlib, io, json, sys
from clfusion.cli.main import main

out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:  # argparse's --help exits
        code = exc.code
heavy = set(json.loads({heavy!r}))
loaded = sorted(m for m in sys.modules if m.split(".")[0] in heavy)
print(json.dumps({{"code": code, "output": out.getvalue(), "loaded": loaded}}))
"""


@pytest.mark.parametrize("argv", [["--help"], ["list"]])
def test_command_imports_no_heavy_package(argv):
    env = {k: v for k, v in os.environ.items() if k != "CLFUSION_PLUGINS"}
    code = PROBE.format(heavy=json.dumps(HEAVY))
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["code"] == 0
    assert result["loaded"] == []
    if argv == ["list"]:  # every built-in really loaded, so the check covers them
        for name in ("exfecam", "joint", "naive-concat", "vision", "audio", "tactile", "radar"):
            assert name in result["output"]
    else:
        assert "usage: clfusion" in result["output"]
