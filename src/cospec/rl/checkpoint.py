"""Atomic checkpoint files for agents."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from cospec.errors import InputFileError, MissingFileError
from cospec.fileio import atomic_write


def save_state(state: dict[str, Any], path: str | Path) -> Path:
    """torch.save `state` to `path` atomically (cospec.fileio)."""
    path = Path(path)
    atomic_write(path, lambda fh: torch.save(state, fh))
    return path


def load_state(path: str | Path) -> dict[str, Any]:
    """Read a state written by save_state; InputFileError (MissingFileError) naming a bad file."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        # our own files hold numpy arrays and plain Python objects besides tensors
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle, zip and torch's own format errors
        raise InputFileError(path, f"not a readable cospec checkpoint ({exc})") from None
    if not isinstance(state, dict):
        raise InputFileError(path, f"holds a {type(state).__name__}, not a cospec checkpoint")
    return state
