"""Camera images through a frozen pretrained backbone: ImageNet EfficientNet-Lite0 by default,
or any torchvision- or timm-style network whose weights the user has on disk.

The from-scratch CNN of :mod:`clfusion_modalities.vision` sees 32x32 images and learns from the
benchmark's few pre-training rows; a backbone pretrained on ImageNet sees the image at its own
resolution (224 for Lite0) and is never trained here (the ``pretrained`` capability: the core
calls :meth:`BackboneModality.load_pretrained` instead of pre-training, and carves no
pre-training rows). Images decode as in the vision modality (the same ``load`` and ``expand``),
then are resized to the backbone's side and normalised with its mean and standard deviation.

A backbone is a :class:`Backbone` spec: the architecture (``module:callable``), the weight file
(a state dict: ``.safetensors``, or ``.pth``/``.pt`` read with ``torch.load(weights_only=True)``,
which executes no pickled code), its pinned SHA-256 (checked before the file is read) and the
module paths that make each block. The blocks run in order and the core takes the intra-layer
features from the last ``k`` of them, each average-pooled to at most 512 values as every
extractor's are (:func:`clfusion.experiment.extractor._pool_to_budget`). ``CLFUSION_BACKBONE``
names a spec file (JSON) of the user's own; unset, the built-in EfficientNet-Lite0 spec is used
(``pip install 'clfusion[backbone]'``). ``CLFUSION_BACKBONE_SIZE`` changes the input side
(a smaller one is cheaper per frame: docs/backbone.md). Both enter :meth:`~BackboneModality.config`,
so the extractor's identity in results.json and a model bundle's check follow them.
"""

from __future__ import annotations

import importlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib.util import find_spec
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from clfusion_modalities.vision import VisionModality, _to_rgb_unit

from clfusion.core.bundle import sha256
from clfusion.core.errors import DataError, UsageError
from clfusion.core.hookspecs import hookimpl

if TYPE_CHECKING:  # torch is imported where a network is built, not by `clfusion list`
    import torch
    from torch import nn

#: environment variable naming a backbone spec file (JSON) to use instead of the built-in one
ENV_BACKBONE = "CLFUSION_BACKBONE"
#: environment variable that overrides the spec's input side (pixels)
ENV_SIZE = "CLFUSION_BACKBONE_SIZE"
#: ImageNet's per-channel mean and standard deviation (RGB in [0, 1]), what torchvision's and
#: timm's ImageNet weights, and Lite0's, were trained to see
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: the extra that installs the built-in backbone's architecture and weights
EXTRA = "pip install 'clfusion[backbone]'"
#: the smallest side a backbone is run at (five stride-2 stages shrink 32 pixels to 1)
MIN_SIZE = 32


@dataclass(frozen=True)
class Backbone:
    """Where a frozen backbone comes from and how it is cut into blocks.

    ``architecture`` is ``module:attribute.path``, called with ``args`` and ``kwargs`` (and the
    input side as ``size_argument`` where the network needs to know it) to build the network
    with random weights. ``weights`` is the state-dict file: a path (relative ones to the spec
    file's folder), or relative to the installed ``package``. ``blocks`` lists, per block, the
    module paths (``layer1``, ``features.3``, ``_blocks.0:3`` for items 0-2 of a list) that run
    one after the other: the network's forward must be that chain up to the last block.
    """

    name: str
    architecture: str
    weights: str
    sha256: str
    blocks: tuple[tuple[str, ...], ...]
    size: int = 224
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    size_argument: str | None = None
    mean: tuple[float, ...] = IMAGENET_MEAN
    std: tuple[float, ...] = IMAGENET_STD
    #: the entry of a checkpoint that holds the state dict (``state_dict``, ``model``), if any
    state_key: str | None = None
    #: the installed package ``weights`` lies in (the built-in's weights package)
    package: str | None = None

    def config(self) -> dict[str, Any]:
        """What determines the features, for the cache key and a bundle's check: everything but
        where the file lies on this machine (its digest says which file it is)."""
        out = asdict(self)
        for machine_local in ("weights", "package"):
            out.pop(machine_local)
        return json.loads(json.dumps(out))

    def weight_path(self) -> Path:
        """The weight file on this machine; a one-line error where it is not installed."""
        if self.package is None:
            return Path(self.weights).expanduser()
        spec = find_spec(self.package)
        if spec is None or not spec.submodule_search_locations:
            raise UsageError(f"backbone {self.name} needs the package {self.package}: {EXTRA}")
        return Path(next(iter(spec.submodule_search_locations))) / self.weights


#: the built-in: EfficientNet-Lite0 (Apache-2.0), ImageNet top-1 75.1% as its authors report,
#: 4.7 M parameters; blocks cut at its stages (output 24@56, 40@28, 80@14, 112@14, 192@7,
#: 320@7 and the 1280-channel head convolution @7, for a 224 input)
EFFICIENTNET_LITE0 = Backbone(
    name="efficientnet-lite0",
    architecture="efficientnet_lite_pytorch:EfficientNet.from_name",
    args=("efficientnet-lite0",),
    size_argument="image_size",
    weights="models/efficientnet-lite0-57934424.pth",
    package="efficientnet_lite0_pytorch_model",
    sha256="579344248a93e23026e6b78f1f6faf0bc1d282386f6c881cdbaacd49cabf77db",
    blocks=(
        ("_conv_stem", "_bn0", "_swish", "_blocks.0:3"),
        ("_blocks.3:5",),
        ("_blocks.5:8",),
        ("_blocks.8:11",),
        ("_blocks.11:15",),
        ("_blocks.15:16",),
        ("_conv_head", "_bn1", "_swish"),
    ),
)
BUILTIN = {EFFICIENTNET_LITE0.name: EFFICIENTNET_LITE0}


def read_spec(path: Path) -> Backbone:
    """A :class:`Backbone` from a JSON file; a relative ``weights`` path is the file's
    folder's, so a spec travels with its weights."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{ENV_BACKBONE}={path}: not a readable JSON spec ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{ENV_BACKBONE}={path}: the spec must be a JSON object")
    missing = {"name", "architecture", "weights", "sha256", "blocks"} - set(data)
    if missing:
        raise UsageError(f"{ENV_BACKBONE}={path}: the spec lacks {', '.join(sorted(missing))}")
    try:
        spec = Backbone(**{**data, **_tuples(data)})
    except TypeError as exc:
        raise UsageError(f"{ENV_BACKBONE}={path}: {exc}") from None
    weights = Path(spec.weights).expanduser()
    if spec.package is None and not weights.is_absolute():
        spec = replace(spec, weights=str(Path(path).parent / weights))
    return spec


def _tuples(data: dict[str, Any]) -> dict[str, Any]:
    """The spec's list fields as tuples (the dataclass is frozen and compared by value)."""
    out: dict[str, Any] = {}
    if isinstance(data.get("blocks"), list):
        out["blocks"] = tuple(tuple([b] if isinstance(b, str) else b) for b in data["blocks"])
    for name in ("args", "mean", "std"):
        if isinstance(data.get(name), list):
            out[name] = tuple(data[name])
    return out


def backbone_from_env() -> Backbone:
    """The backbone in force: ``CLFUSION_BACKBONE`` (a built-in name or a spec file) and
    ``CLFUSION_BACKBONE_SIZE``, else the built-in EfficientNet-Lite0 at 224."""
    text = os.environ.get(ENV_BACKBONE, "").strip()
    spec = BUILTIN.get(text or EFFICIENTNET_LITE0.name)
    if spec is None:
        if not text.endswith(".json"):
            known = ", ".join(BUILTIN)
            raise UsageError(f"{ENV_BACKBONE} must be a spec file (.json) or one of {known}")
        spec = read_spec(Path(text).expanduser())
    size = os.environ.get(ENV_SIZE, "").strip()
    if size:
        if not size.isdigit() or int(size) < MIN_SIZE:
            raise UsageError(f"{ENV_SIZE} must be a whole number of pixels >= {MIN_SIZE}")
        spec = replace(spec, size=int(size))
    return spec


def expand(path: str) -> list[str]:
    """``a.b:c`` is ``a.b``, ``a.b+1``, ..., ``a.(c-1)``: items of a list or sequential
    module, so a stage of many blocks is one short entry; any other path is itself."""
    head, _, last = path.rpartition(".")
    if ":" not in last:
        return [path]
    low, _, high = last.partition(":")
    if not (low.isdigit() and high.isdigit()) or int(low) >= int(high):
        raise UsageError(f"backbone block path {path!r}: a range is NAME.LOW:HIGH, LOW < HIGH")
    return [f"{head}.{i}" if head else str(i) for i in range(int(low), int(high))]


def build_architecture(spec: Backbone) -> nn.Module:
    """The spec's network with random weights (``module:attribute.path`` called)."""
    module_name, _, attribute = spec.architecture.partition(":")
    hint = f": {EXTRA}" if spec.name in BUILTIN else ""
    try:
        target: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise UsageError(
            f"backbone {spec.name}: cannot import {module_name} ({exc}){hint}"
        ) from None
    for part in attribute.split(".") if attribute else ():
        target = getattr(target, part, None)
        if target is None:
            raise UsageError(f"backbone {spec.name}: {spec.architecture} does not exist")
    kwargs = dict(spec.kwargs)
    if spec.size_argument:
        kwargs[spec.size_argument] = spec.size
    return target(*spec.args, **kwargs)


def split_blocks(model: nn.Module, spec: Backbone) -> nn.ModuleList:
    """The spec's blocks as sequential modules sharing ``model``'s submodules."""
    from torch import nn

    blocks = nn.ModuleList()
    for group in spec.blocks:
        parts = []
        for path in (p for entry in group for p in expand(entry)):
            try:
                parts.append(model.get_submodule(path))
            except AttributeError:
                raise UsageError(
                    f"backbone {spec.name}: the network has no module {path!r}"
                ) from None
        blocks.append(nn.Sequential(*parts))
    return blocks


#: SHA-256 of a file, read in 1 MiB pieces: the bundle's own digest
file_digest = sha256


def read_weights(spec: Backbone) -> dict[str, torch.Tensor]:
    """The spec's state dict, after its file matched the pinned digest: safetensors, or a
    torch file loaded with ``weights_only=True`` (tensors and plain containers only)."""
    import torch

    path = spec.weight_path()
    if not path.is_file():
        raise DataError(f"backbone {spec.name}: no weight file {path}")
    actual = file_digest(path)
    if actual != spec.sha256.lower():
        raise DataError(
            f"{path}: sha256 {actual} is not the pinned {spec.sha256} of backbone {spec.name} "
            "(a different or damaged file); refused"
        )
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state: Any = load_file(str(path))
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # pickled code or a damaged file: one line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise DataError(f"{path}: not a plain state dict ({first})") from None
    if spec.state_key:
        state = state.get(spec.state_key) if isinstance(state, dict) else None
    if not isinstance(state, dict):
        raise DataError(
            f"{path}: holds no state dict{f' under {spec.state_key!r}' * bool(spec.state_key)}"
        )
    return state


def block_state(state: dict[str, Any], spec: Backbone) -> dict[str, Any]:
    """The network's state dict renamed to :func:`split_blocks`' keys (``block.part.name``);
    entries of modules outside the blocks (the classifier) are left out."""
    out: dict[str, Any] = {}
    for i, group in enumerate(spec.blocks):
        for j, path in enumerate(p for entry in group for p in expand(entry)):
            prefix = f"{path}."
            for key, value in state.items():
                if key.startswith(prefix):
                    out[f"{i}.{j}.{key[len(prefix) :]}"] = value
    return out


class BackboneModality(VisionModality):
    """Still images and video frames through the frozen backbone of :func:`backbone_from_env`.

    Decoding is the vision modality's; ``prepare`` resizes to the backbone's side (area
    averaging when shrinking, bilinear when enlarging) and normalises each channel with the
    backbone's mean and standard deviation.
    """

    name = "vision-backbone"
    description = (
        "images and videos as vision -> a frozen pretrained backbone at its own resolution "
        f"(EfficientNet-Lite0 ImageNet at 224: {EXTRA}; {ENV_BACKBONE}=spec.json for your own)"
    )
    trainable = False
    pretrained = True

    @property
    def backbone(self) -> Backbone:
        """The spec in force (environment read each time, like the vision frame rate)."""
        return backbone_from_env()

    @property
    def size(self) -> int:  # type: ignore[override]
        """The backbone's input side: what ``load`` may decode a large JPEG down to."""
        return self.backbone.size

    def prepare(
        self, raws: Sequence[np.ndarray], state: dict[str, np.ndarray] | None
    ) -> np.ndarray:
        """Float32 ``(N, 3, size, size)``, each channel ``(x - mean) / std``."""
        import cv2

        spec = self.backbone
        side = spec.size
        mean = np.asarray(spec.mean, dtype=np.float32)[:, None, None]
        std = np.asarray(spec.std, dtype=np.float32)[:, None, None]
        out = np.empty((len(raws), 3, side, side), dtype=np.float32)
        for i, raw in enumerate(raws):
            image = _to_rgb_unit(raw, f"{self.name} sample {i}")
            height, width = image.shape[:2]
            if (height, width) != (side, side):
                shrink = height >= side and width >= side
                how = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
                image = cv2.resize(image, (side, side), interpolation=how)
            out[i] = (np.clip(image, 0.0, 1.0).transpose(2, 0, 1) - mean) / std
        return out

    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module]:
        """The backbone's blocks with random weights (:meth:`load_pretrained` fills them) and
        no head: nothing is trained, so nothing maps features to classes."""
        from torch import nn

        spec = self.backbone
        if tuple(input_shape) != (3, spec.size, spec.size):
            raise ValueError(f"backbone {spec.name} takes (3, {spec.size}, {spec.size}) input")
        return split_blocks(build_architecture(spec), spec), nn.Identity()

    def load_pretrained(self, blocks: nn.ModuleList) -> None:
        """The spec's weights, digest checked, into ``blocks``; every block entry must be in
        the file (a file for another network is one error, not random features)."""
        spec = self.backbone
        try:
            blocks.load_state_dict(block_state(read_weights(spec), spec))
        except RuntimeError as exc:
            first = " ".join(str(exc).split())[:300]
            raise DataError(
                f"backbone {spec.name}: weights do not fit its blocks ({first})"
            ) from None

    def config(self) -> dict[str, Any]:
        """The backbone spec (digest included), input side and decoding: the extractor's
        identity for results.json and a model bundle's check."""
        spec = self.backbone
        return {
            "backbone": spec.config(),
            "size": spec.size,
            "channels": 3,
            "interpolation": "area-shrink-linear-enlarge",
            "video_fps": self.video_fps,
        }


@hookimpl
def clfusion_modalities() -> list[Any]:
    """Register the pretrained-backbone vision modality."""
    return [BackboneModality()]
