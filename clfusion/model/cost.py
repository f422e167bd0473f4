"""What a bundle will cost in memory, computed from what it declares before anything is built.

A 2 MB bundle may declare a tactile ``input_shape`` of ``[9, 7456540]``: the network built from
it then asks for 30.5 GB (its head's first layer is as wide as the flattened input), and
bounding the input alone does not see that. So each domain's network is built first on
torch's ``meta`` device, which records shapes and allocates nothing, to count its parameters
and the activations of one window through its blocks; the strategy's state is counted from
the tensor shapes its safetensors header declares. A bundle whose total is over the budget is
refused in one line before any real tensor is made.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from clfusion.core.errors import DataError, UsageError

#: bytes a loaded model may need (parameters, one window's activations, the strategy's state):
#: 2 GiB, thousands of times what the shipped modalities' models need (docs/bundle.md)
DEFAULT_BUDGET = 2 << 30
#: the variable that sets the budget where no option can (``clfusion ros``, Python)
BUDGET_ENV = "CLFUSION_MODEL_BUDGET"
#: a packed triangle is unpacked into a square when used: at most twice its bytes
STATE_EXPANSION = 2
_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


@dataclass
class Cost:
    """What loading one bundle will hold in memory, by part."""

    parameters: int = 0  # float32 values of every network built (blocks and head)
    activations: int = 0  # float32 values of one window through each domain's blocks
    state_bytes: int = 0  # the strategy's tensors, unpacked

    @property
    def total(self) -> int:
        return 4 * (self.parameters + self.activations) + self.state_bytes

    def describe(self) -> str:
        return (
            f"{_size(self.total)}: {self.parameters:,} parameters, {self.activations:,} "
            f"activation values for one window, {_size(self.state_bytes)} of strategy state"
        )


def parse_size(text: str) -> int:
    """``2G``, ``512M``, ``1500000`` (bytes): a budget as a user writes it."""
    raw = str(text).strip().upper().removesuffix("B").removesuffix("I")
    unit = raw[-1:] if raw[-1:] in _UNITS and raw[-1:] else ""
    try:
        value = float(raw[: len(raw) - len(unit)] if unit else raw)
    except ValueError:
        raise UsageError(f"memory budget {text!r}: write bytes or a size like 4G or 512M") from None
    if not np.isfinite(value) or value <= 0:
        raise UsageError(f"memory budget {text!r} must be a positive size")
    return int(value * _UNITS[unit])


def budget(given: int | str | None = None) -> int:
    """The budget in bytes: ``given``, else :data:`BUDGET_ENV`, else :data:`DEFAULT_BUDGET`."""
    if given is not None:
        return given if isinstance(given, int) else parse_size(given)
    env = os.environ.get(BUDGET_ENV)
    return parse_size(env) if env else DEFAULT_BUDGET


def network_cost(modality: Any, shape: tuple[int, ...], n_classes: int) -> tuple[int, int] | None:
    """``(parameters, activations)`` of ``modality``'s network for ``shape``, built on the meta
    device (nothing allocated); ``(0, inputs)`` for an identity extractor; ``None`` where a
    network cannot be built on the meta device (a third-party one doing its own arithmetic),
    which is then built for real as before. A shape the network refuses (the wrong rank) is a
    ``ValueError`` (or ``TypeError``) for the caller to name."""
    import torch

    inputs = int(np.prod(shape, dtype=object))
    try:
        with torch.device("meta"):
            built = modality.build_network(shape, max(n_classes, 1))
            if built is None:
                return 0, inputs
            blocks, head = built
            params = sum(p.numel() for m in (blocks, head) for p in m.parameters())
            params += sum(b.numel() for m in (blocks, head) for b in m.buffers())
            return int(params), inputs + _activations(blocks, shape)
    except (NotImplementedError, RuntimeError):
        return None


def _activations(blocks: Any, shape: tuple[int, ...]) -> int:
    """Values every leaf module outputs for one window (batch 1), on the meta device."""
    import torch

    seen: list[int] = []

    def count(_module: Any, _inputs: Any, output: Any) -> None:
        if isinstance(output, torch.Tensor):
            seen.append(output.numel())

    leaves = [m for m in blocks.modules() if not list(m.children())]
    hooks = [m.register_forward_hook(count) for m in leaves]
    blocks.eval()  # as features are computed: batch norm takes a batch of one
    try:
        with torch.no_grad():
            x = torch.zeros((1, *shape))
            for block in blocks:
                x = block(x)
    finally:
        for hook in hooks:
            hook.remove()
    return int(sum(seen))


def state_bytes(bundle: Any, name: str) -> int:
    """Bytes the tensors of the bundle's safetensors file ``name`` declare, read from its
    header alone (times :data:`STATE_EXPANSION`); 0 where the file is not listed."""
    from safetensors import SafetensorError, safe_open

    if not bundle.has(name):
        return 0
    file = bundle.path / name
    total = 0
    try:
        with safe_open(str(file), framework="numpy") as fh:
            for key in fh.keys():  # noqa: SIM118
                piece = fh.get_slice(key)
                width = np.dtype(_NUMPY_DTYPES.get(piece.get_dtype(), "f8")).itemsize
                total += width * int(np.prod(piece.get_shape(), dtype=object))
    except (SafetensorError, OSError, ValueError) as exc:
        raise DataError(f"{file}: not a safetensors file ({exc})") from None
    return STATE_EXPANSION * total


_NUMPY_DTYPES = {
    "F16": "f2", "BF16": "f2", "F32": "f4", "F64": "f8", "I8": "i1", "U8": "u1", "I16": "i2",
    "U16": "u2", "I32": "i4", "U32": "u4", "I64": "i8", "U64": "u8", "BOOL": "?",
}  # fmt: skip


def check_budget(cost: Cost, limit: int, where: Any) -> None:
    """Refuse, in one line, a bundle whose ``cost`` is over ``limit`` bytes."""
    if cost.total > limit:
        raise DataError(
            f"{where}: loading this model would need {cost.describe()}; over the "
            f"{_size(limit)} budget (raise it with --memory-budget or {BUDGET_ENV} if the "
            "model is one you trust)"
        )


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"
