"""Atomic checkpoint files for agents."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from cospec.fileio import atomic_write


def save_state(state: dict[str, Any], path: str | Path) -> Path:
    """torch.save `state` to `path` atomically (cospec.fileio)."""
    path = Path(path)
    atomic_write(path, lambda fh: torch.save(state, fh))
    return path


def load_state(path: str | Path) -> dict[str, Any]:
    """Read a state written by save_state; a missing file raises FileNotFoundError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    # our own files hold numpy arrays and plain Python objects besides tensors
    return torch.load(path, map_location="cpu", weights_only=False)
