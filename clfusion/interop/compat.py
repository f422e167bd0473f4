"""Import Avalanche on machines where torchvision is a CUDA build beside a CPU torch.

Such a torchvision registers kernels for ``torchvision::nms`` at import and fails with
"operator torchvision::nms does not exist" because its compiled library could not load. Defining
the two operator schemas first lets the import finish; clfusion never calls these operators.
Where torchvision imports normally this module does nothing. Avalanche (the optional extra
``clfusion[avalanche]``) is imported only through :func:`import_avalanche`, lazily, by
:mod:`clfusion.interop.avalanche`; clfusion's own stream never imports it.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from types import ModuleType

_SCHEMAS = (
    "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
)
_keep: list = []  # the Library object must stay alive for its definitions to persist


def _ensure_torchvision() -> None:
    try:
        importlib.import_module("torchvision")
        return
    except RuntimeError as exc:
        if "torchvision::nms" not in str(exc):
            raise
    import torch

    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]
    lib = torch.library.Library("torchvision", "DEF")
    for schema in _SCHEMAS:
        lib.define(schema)
    _keep.append(lib)
    importlib.import_module("torchvision")


def import_avalanche() -> ModuleType:
    """Return the ``avalanche`` package, making torchvision importable first if needed."""
    if "avalanche" not in sys.modules:
        _ensure_torchvision()
    with warnings.catch_warnings():
        # Avalanche imports optional solver and JAX packages that warn about themselves at
        # import; none of it concerns clfusion's users.
        warnings.filterwarnings("ignore", message="no QP solver found")
        warnings.filterwarnings("ignore", message="JAXopt is no longer maintained")
        return importlib.import_module("avalanche")
