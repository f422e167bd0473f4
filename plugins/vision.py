"""Images and videos: any size, bit depth and channel count, as 3-channel 32x32 RGB for the
paper's CNN.

A video (``.mp4``, ``.avi``) listed in a manifest becomes one sample per frame taken at
:attr:`VisionModality.video_fps` frames per second (10 as the paper; ``CLFUSION_VIDEO_FPS``
overrides it without touching the manifest). The expansion happens when the manifest is read,
through the modality's :meth:`~VisionModality.expand` hook, and every frame gets the video as its
group, so a split never puts frames of one video on both sides.

The extractor is the paper's Table 1 "domain 1" stack (five Conv2d -> BatchNorm2d -> ReLU
blocks, then a Flatten / 2000 / 1000 / classes MLP head used only for pre-training). Every block
ends in a ReLU, so the intra-layer features the core takes from the last blocks are nonnegative,
which FeCAM's square-root (Tukey) transform requires.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core.errors import DataError, UsageError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.modality import ModalityBase, dry_run

if TYPE_CHECKING:  # OpenCV and torch are imported where they are used, not by `clfusion list`
    import torch
    from torch import nn

#: (out_channels, kernel, stride, padding) of each block, as in the paper's Table 1 (domain 1).
CONV_LAYERS: tuple[tuple[int, int, int, int], ...] = (
    (16, 3, 1, 1),
    (32, 3, 2, 1),
    (64, 3, 2, 1),
    (64, 3, 3, 0),
    (128, 2, 2, 0),
)
#: hidden widths of the pre-training head (Table 1: Linear 2000, Linear 1000, Linear classes).
HEAD_HIDDEN: tuple[int, ...] = (2000, 1000)
#: the random warp of a pre-training view: largest rotation (degrees), scale range, largest
#: shift (pixels of a ``size``-pixel side)
AUGMENT: dict[str, Any] = {"degrees": 10.0, "scale": (0.9, 1.1), "shift_px": 3.0}
#: quarter turns the auxiliary pre-training head tells apart (Gidaris et al. 2018)
ROTATIONS: tuple[int, ...] = (0, 1, 2, 3)
#: file endings decoded as videos (one sample per extracted frame)
VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi")
#: environment variable that sets the frame rate videos are sampled at (frames per second)
ENV_VIDEO_FPS = "CLFUSION_VIDEO_FPS"
#: the most pixels (width x height) an image or a video frame may have: read from the file's
#: header before anything is decoded, so a huge image is one error, not gigabytes of memory
MAX_PIXELS = 50_000_000
#: environment variable that raises (or lowers) :data:`MAX_PIXELS`
ENV_MAX_PIXELS = "CLFUSION_MAX_PIXELS"
_PNG = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they hold the size
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def max_pixels() -> int:
    """The pixel limit: ``CLFUSION_MAX_PIXELS`` if set, else :data:`MAX_PIXELS`."""
    text = os.environ.get(ENV_MAX_PIXELS, "").strip().replace("_", "")
    if not text:
        return MAX_PIXELS
    try:
        limit = int(float(text))  # "200000000" or "2e8"
    except (ValueError, OverflowError):
        limit = 0
    if limit < 1:
        raise UsageError(f"{ENV_MAX_PIXELS} must be a positive number of pixels, got {text!r}")
    return limit


def check_pixels(width: int, height: int, what: str) -> None:
    """Refuse a ``width`` x ``height`` image or frame over :func:`max_pixels`, in one line."""
    limit = max_pixels()
    if width * height > limit:
        raise DataError(
            f"{what} is {width}x{height} ({width * height / 1e6:.1f} megapixels), over the "
            f"limit of {limit / 1e6:g} megapixels; set {ENV_MAX_PIXELS} to a higher pixel "
            "count to decode it"
        )


def header_size(data: bytes | np.ndarray) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG, JPEG or BMP header, ``None`` for other content.

    PNG: the IHDR chunk (bytes 16-24). BMP: the info header (a negative height is a top-down
    image). JPEG: the first start-of-frame segment, found by walking the segments from the
    start (their lengths are in the file), so the scan stops before the compressed data.
    """
    head = bytes(data[:64]) if len(data) > 64 else bytes(data)
    if head.startswith(_PNG) and len(head) >= 24:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head.startswith(b"BM") and len(head) >= 26:
        if int.from_bytes(head[14:18], "little") == 12:  # the old OS/2 header: 16-bit sides
            return int.from_bytes(head[18:20], "little"), int.from_bytes(head[20:22], "little")
        width = int.from_bytes(head[18:22], "little", signed=True)
        return abs(width), abs(int.from_bytes(head[22:26], "little", signed=True))
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(bytes(data[: 1 << 20]))  # the frame header sits in the first segments
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` of a JPEG's first start-of-frame segment, ``None`` if none is found
    before the image data."""
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # segments without a length
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before
            return None
        if marker in _JPEG_SOF and pos + 9 <= len(data):
            height = int.from_bytes(data[pos + 5 : pos + 7], "big")
            return int.from_bytes(data[pos + 7 : pos + 9], "big"), height
        pos += 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
    return None


def reduced_flag(width: int, height: int, size: int) -> tuple[int, int]:
    """``(cv2 flag, factor)``: decode at 1/2, 1/4 or 1/8 scale, the largest factor that keeps
    both sides at least ``size`` (the network input every image is resized to anyway);
    ``IMREAD_UNCHANGED`` and 1 when no reduction leaves that much."""
    import cv2

    for factor in (8, 4, 2):
        if width // factor >= size and height // factor >= size:
            # EXIF orientation ignored: a full-size decode (IMREAD_UNCHANGED) ignores it too
            flag = getattr(cv2, f"IMREAD_REDUCED_COLOR_{factor}") | cv2.IMREAD_IGNORE_ORIENTATION
            return flag, factor
    return cv2.IMREAD_UNCHANGED, 1


def read_video(path: Path, fps: float) -> list[np.ndarray]:
    """Decode ``path`` with OpenCV and keep ``fps`` frames per second of video, as RGB uint8.

    Frame ``i`` of the file starts at ``i / native_fps`` seconds; it is kept when it is the
    first frame at or after one of the instants ``0, 1/fps, 2/fps, ...``. A 3 s clip at 25 fps
    sampled at 10 fps gives 30 frames (0, 3, 5, 8, 10, ...); at a rate at or above the file's
    own every frame is kept. Frames are counted by reading, because the frame count a
    container header reports is often wrong.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DataError(f"cannot read video {path}: no such file")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise DataError(f"cannot read video {path}: not a video OpenCV can open")
        native = float(capture.get(cv2.CAP_PROP_FPS))
        if not (math.isfinite(native) and native > 0):
            raise DataError(f"cannot read video {path}: the file gives no frame rate")
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        check_pixels(width, height, f"video {path}: a frame")
        frames: list[np.ndarray] = []
        last_slot = -1
        i = 0
        while True:
            ok, frame = capture.read()
            if not ok or frame is None:
                break
            slot = math.floor(i * fps / native + 1e-9)
            if slot > last_slot:
                last_slot = slot
                if frame.ndim == 3 and frame.shape[2] == 3:
                    frame = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                frames.append(frame)
            i += 1
    finally:
        capture.release()
    if not frames:
        raise DataError(f"cannot read video {path}: no frames could be decoded")
    return frames


def _to_rgb_unit(image: np.ndarray, where: str) -> np.ndarray:
    """Return ``image`` as float32 ``(H, W, 3)`` RGB in [0, 1].

    8- and 16-bit images are scaled by their dtype's maximum (what image files hold); other
    integer types are refused rather than guessed at. Float images must already lie in [0, 1],
    because guessing their scale per image would make two images of one scene prepare
    differently. Gray is replicated to three channels and an alpha channel is dropped (what the
    file stores under it is kept), matching what common image libraries do when asked for RGB.
    """
    if not isinstance(image, np.ndarray):
        raise DataError(f"{where}: expected an image array, got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        image = image[:, :, :3]
    else:
        raise DataError(
            f"{where}: expected an (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) image, "
            f"got shape {image.shape}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise DataError(f"{where}: image is empty (shape {image.shape})")
    if image.dtype == np.bool_:
        return image.astype(np.float32)
    if image.dtype in (np.uint8, np.uint16):
        return image.astype(np.float32) / np.float32(np.iinfo(image.dtype).max)
    if np.issubdtype(image.dtype, np.integer):
        # an int64 array of 0..255 values scaled by its dtype maximum would silently be black
        raise DataError(
            f"{where}: integer images must be uint8 or uint16 (got {image.dtype}); "
            "convert them, or pass floats in [0, 1]"
        )
    if np.issubdtype(image.dtype, np.floating):
        out = image.astype(np.float32)
        if not np.all(np.isfinite(out)):
            raise DataError(f"{where}: image contains NaN or infinite values")
        if out.min() < 0.0 or out.max() > 1.0:
            raise DataError(
                f"{where}: float image values must lie in [0, 1], "
                f"got [{out.min():.4g}, {out.max():.4g}]"
            )
        return out
    raise DataError(f"{where}: unsupported pixel type {image.dtype}")


class VisionModality(ModalityBase):
    """Still images (PNG, JPEG, BMP) classified by the paper's domain-1 CNN.

    ``load`` returns the decoded pixels in RGB order with their original dtype and size (BGR
    from OpenCV is reordered there), so arrays handed to :meth:`prepare` directly follow the same
    convention; except that a JPEG at least 2 ``size`` wide and high is decoded by libjpeg at
    1/2, 1/4 or 1/8 scale (:func:`reduced_flag`), never below ``size``, since it is resized to
    ``size`` anyway. PNG and BMP decode at full size: OpenCV has no scaled decoder for them (it
    decodes in full, then subsamples bilinearly, which drops thin strokes). Every image's header
    is read first and one over :func:`max_pixels` is refused before it is decoded.
    ``prepare`` resizes with ``INTER_AREA`` (averaging, no aliasing when shrinking)
    to ``size`` x ``size``: the Table 1 strides reduce 32x32 to 128x1x1.
    """

    name = "vision"
    description = (
        "images (png/jpg/bmp, any size, gray/RGB/RGBA, 8/16-bit) and videos (mp4/avi, frames "
        "at 10 fps) -> 32x32 RGB CNN"
    )
    extensions = (".png", ".jpg", ".jpeg", ".bmp", *VIDEO_EXTENSIONS)
    #: a sample is one image: over ROS, one message per frame
    takes_frames = True
    #: frames per second taken from a video (paper: 10); ``CLFUSION_VIDEO_FPS`` overrides it.
    default_video_fps = 10.0
    #: side of the square network input; the Table 1 strides need at least 26 pixels.
    size = 32
    # The pre-training objective: cross-entropy with label smoothing on randomly warped
    # images plus a 4-way rotation-prediction head (:meth:`augment`, :meth:`auxiliary`). On
    # av-digits it lifts the AUROC of never-seen digits from 0.86 (plain cross-entropy, 12
    # epochs) to 0.93 through the two-pass trainer before the one-pass objective (not yet
    # re-measured; 0.95 with the study's own draws; 24 epochs), known
    # accuracy 97% (tools/extractor_study.py, seeds 0-2). About 1 s an epoch for ~1000 32x32
    # images on one CPU thread.
    epochs = 24
    #: the 24 epochs are those of 640 rows (av-digits' four held-out digits before the whole
    #: pool was vendored): about 240 optimiser steps whatever the pool (2000 rows: 8 epochs)
    reference_rows = 640
    batch_size = 64
    lr = 1e-3
    augment_batches = True
    label_smoothing = 0.1
    auxiliary_classes = len(ROTATIONS)

    @property
    def video_fps(self) -> float:
        """The frame rate videos are sampled at: ``CLFUSION_VIDEO_FPS`` if set, else
        :attr:`default_video_fps`."""
        text = os.environ.get(ENV_VIDEO_FPS, "").strip()
        if not text:
            return float(self.default_video_fps)
        try:
            fps = float(text)
        except ValueError:
            fps = float("nan")
        if not (math.isfinite(fps) and fps > 0):
            raise UsageError(
                f"{ENV_VIDEO_FPS} must be a positive number of frames per second, got {text!r}"
            )
        return fps

    def expand(self, path: Path) -> list[np.ndarray] | None:
        """A video's frames at :attr:`video_fps` (RGB uint8, one sample each); ``None`` for an
        image, which stays one sample decoded later by :meth:`load`."""
        if Path(path).suffix.lower() not in VIDEO_EXTENSIONS:
            return None
        return read_video(Path(path), self.video_fps)

    def load(self, path: Path) -> np.ndarray:
        """Decode one image file into an RGB (or gray) array of its own size and dtype.

        The bytes are read with numpy and decoded with ``cv2.imdecode`` rather than
        ``cv2.imread`` so that paths OpenCV cannot open (non-ASCII names on some platforms)
        still work and a failure can be told apart from a missing file. The size comes from
        the header first (:func:`header_size`, :func:`check_pixels`); a large JPEG decodes at
        reduced scale (class docstring).
        """
        import cv2

        path = Path(path)
        if path.suffix.lower() in VIDEO_EXTENSIONS:
            raise DataError(
                f"{path} is a video: its frames are samples of their own (see expand()), "
                "not one image"
            )
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise DataError(f"cannot read image {path}: {reason}") from exc
        if data.size == 0:
            raise DataError(f"cannot read image {path}: file is empty")
        flag = cv2.IMREAD_UNCHANGED
        size = header_size(data)
        if size is None:
            raise DataError(f"cannot read image {path}: not a PNG, JPEG or BMP file")
        check_pixels(*size, f"image {path}")
        if data[:2].tobytes() == b"\xff\xd8":  # JPEG decodes at reduced scale natively
            flag, _ = reduced_flag(*size, self.size)
        try:
            image = cv2.imdecode(data, flag)
        except cv2.error as exc:  # a header OpenCV refuses (e.g. an absurd width) raises
            reason = " ".join(str(exc).rpartition("error:")[2].split()) or "cv2.error"
            raise DataError(f"cannot read image {path}: OpenCV refused it ({reason})") from None
        if image is None or image.size == 0:
            raise DataError(f"cannot read image {path}: not an image OpenCV can decode")
        if image.ndim == 3 and image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        elif image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
        elif not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)):
            raise DataError(f"cannot read image {path}: unsupported layout {image.shape}")
        return image

    def prepare(
        self, raws: Sequence[np.ndarray], state: dict[str, np.ndarray] | None
    ) -> np.ndarray:
        """Return float32 ``(N, 3, size, size)`` in [0, 1]; ``state`` is unused (no statistics)."""
        import cv2

        out = np.empty((len(raws), 3, self.size, self.size), dtype=np.float32)
        for i, raw in enumerate(raws):
            image = _to_rgb_unit(raw, f"vision sample {i}")
            if image.shape[:2] != (self.size, self.size):
                image = cv2.resize(image, (self.size, self.size), interpolation=cv2.INTER_AREA)
            out[i] = np.clip(image, 0.0, 1.0).transpose(2, 0, 1)
        return out

    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module]:
        """Build the Table 1 domain-1 blocks and head for ``input_shape`` = ``(C, H, W)``.

        The head's input width is found by a dry run, so another ``size`` still gives a
        consistent network (or a clear error when the strides would shrink it to nothing).
        """
        if len(input_shape) != 3:
            raise ValueError(f"vision network needs (C, H, W) input, got {input_shape}")
        from torch import nn

        blocks = nn.ModuleList()
        in_ch = input_shape[0]
        for out_ch, kernel, stride, padding in CONV_LAYERS:
            blocks.append(
                nn.Sequential(
                    nn.Conv2d(in_ch, out_ch, kernel_size=kernel, stride=stride, padding=padding),
                    nn.BatchNorm2d(out_ch),
                    nn.ReLU(inplace=True),
                )
            )
            in_ch = out_ch
        flat = _flat_output_size(blocks, input_shape)
        layers: list[nn.Module] = [nn.Flatten()]
        width = flat
        for hidden in HEAD_HIDDEN:
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        layers.append(nn.Linear(width, n_classes))
        return blocks, nn.Sequential(*layers)

    def augment(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A random affine warp of each image (:data:`AUGMENT`: rotation, scale, shift),
        padded with black: a digit or object seen a little turned, nearer or off-centre."""
        return warp(x, generator, self.size)

    def auxiliary(
        self, x: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each image turned by a random number of quarter turns, and that number: the features
        must then say which way up a shape is, which a never-seen class's features tell less
        clearly than a known one's (Hendrycks et al. 2019 use the same task to detect them)."""
        import torch

        turns = torch.randint(0, len(ROTATIONS), (len(x),), generator=generator)
        out = x.clone()
        for k in ROTATIONS[1:]:
            pick = (turns == k).to(x.device)
            out[pick] = torch.rot90(x[pick], k, (2, 3))
        return out, turns

    def config(self) -> dict[str, Any]:
        """Architecture, input geometry and optimiser settings: the weight cache key."""
        return {
            **super().config(),
            "size": self.size,
            "channels": 3,
            "interpolation": "area",
            "conv_layers": [list(layer) for layer in CONV_LAYERS],
            "head_hidden": list(HEAD_HIDDEN),
            "video_fps": self.video_fps,
            "augment": {k: list(v) if isinstance(v, tuple) else v for k, v in AUGMENT.items()},
            "auxiliary": "rotation",
        }


def warp(x: torch.Tensor, generator: torch.Generator, size: int) -> torch.Tensor:
    """Each image of ``x`` (``(N, C, H, W)``) rotated, scaled and shifted at random within
    :data:`AUGMENT` (shift in pixels of a ``size``-pixel side), bilinear, black outside."""
    import torch
    import torch.nn.functional as F

    n = len(x)
    angle = (torch.rand(n, generator=generator) * 2 - 1) * math.radians(AUGMENT["degrees"])
    low, high = AUGMENT["scale"]
    scale = low + (high - low) * torch.rand(n, generator=generator)
    shift = (torch.rand(n, 2, generator=generator) * 2 - 1) * (2 * AUGMENT["shift_px"] / size)
    cos, sin = torch.cos(angle) / scale, torch.sin(angle) / scale
    theta = torch.stack(
        [torch.stack([cos, -sin, shift[:, 0]], 1), torch.stack([sin, cos, shift[:, 1]], 1)], 1
    ).to(x.device)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, align_corners=False, padding_mode="zeros")


def _flat_output_size(blocks: nn.ModuleList, input_shape: tuple[int, ...]) -> int:
    """Flattened size of the last block's output for one sample of ``input_shape``.

    Uses a 2-sample zero batch in eval mode so BatchNorm statistics are left untouched and no
    random numbers are drawn (the caller's seeded initialisation stays reproducible).
    """
    try:
        x = dry_run(blocks, input_shape)
    except RuntimeError as exc:
        raise ValueError(f"input {input_shape} is too small for the vision network") from exc
    if x.numel() == 0:
        raise ValueError(f"input {input_shape} is too small for the vision network")
    return int(x[0].numel())


@hookimpl
def clfusion_modalities() -> list[Any]:
    """Register the vision modality."""
    return [VisionModality()]
