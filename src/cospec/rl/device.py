"""Which torch device a run uses: ``auto``, ``cpu``, ``cuda`` or ``cuda:i``."""

from __future__ import annotations

import re
from typing import Any

from cospec.errors import ConfigError

_DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


def check_device(spec: str) -> None:
    """ConfigError naming ``device`` unless `spec` is auto, cpu, cuda or cuda:i."""
    if not isinstance(spec, str) or not _DEVICE.match(spec):
        raise ConfigError(f"device must be auto, cpu, cuda or cuda:i, got {spec!r}")


def resolve_device(spec: str) -> Any:
    """The torch.device `spec` names; ``auto`` is the first GPU when one is visible, else the CPU.

    A ``cuda`` device on a machine where torch sees none (or too few) raises ConfigError.
    """
    import torch

    check_device(spec)
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(spec)
    if device.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = device.index or 0
        if index >= n:
            raise ConfigError(
                f"device {spec!r}: torch sees {n} CUDA device(s) on this machine"
                + ("" if n else " (use device cpu or auto)")
            )
    return device


def native_bf16(device: Any) -> bool:
    """True when `device` (a torch.device) multiplies bfloat16 natively: a CPU with AVX512_BF16
    or AMX, or a CUDA GPU that torch says supports bfloat16 (Ampere and later)."""
    import torch

    if device.type == "cuda":
        try:  # torch >= 2.3 counts emulation as support unless told not to
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
        except TypeError:  # pragma: no cover - older torch
            return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        return any(getattr(torch.cpu, name, lambda: False)() for name in checks)
    return False
