"""Crash-safe file writes (a temporary file beside the target, fsync, then rename), and the
readers of input files that report a bad file one way: :class:`~cospec.errors.InputFileError`,
``PATH: PROBLEM``."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from cospec.errors import InputFileError, MissingFileError


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> Path:
    """Write ``path`` through ``write(fileobj)`` so that readers see the old or the new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(data))


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def json_default(o: Any) -> Any:
    """``json.dumps`` default for numpy numbers and arrays, and paths."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"value of type {type(o).__name__} is not JSON-serialisable")


def write_json(path: str | os.PathLike[str], data: Any, indent: int = 2) -> Path:
    """Write ``data`` as indented JSON, atomically (numpy numbers and arrays allowed)."""
    return write_text(path, json.dumps(data, indent=indent, default=json_default) + "\n")


def _check_file(path: Path) -> None:
    if not path.exists():
        raise MissingFileError(path)
    if path.is_dir():
        raise InputFileError(path, "is a directory, not a file")


def read_json(path: str | os.PathLike[str]) -> Any:
    """The JSON value in ``path``; InputFileError naming the file and the problem otherwise."""
    path = Path(path)
    _check_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputFileError(path, "not UTF-8 text, so not JSON") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot be read ({exc.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(
            path, f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None


def read_json_object(path: str | os.PathLike[str]) -> dict[str, Any]:
    """:func:`read_json` of a file that must hold a JSON object."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputFileError(path, f"holds a JSON {type(data).__name__}, not an object")
    return data


def read_npz(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` archive (no pickles); InputFileError naming the problem."""
    path = Path(path)
    _check_file(path)
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise InputFileError(path, "a single NumPy array (.npy), not an .npz archive")
        with z:
            return {k: z[k] for k in z.files}
    except InputFileError:
        raise
    except ValueError as exc:
        if "pickled" in str(exc):  # numpy's guess when the bytes are neither zip nor .npy
            detail = "neither a zip archive nor a NumPy array"
        else:
            detail = str(exc)
        raise InputFileError(path, f"not a readable .npz archive ({detail})") from None
    except Exception as exc:  # zipfile.BadZipFile, EOFError, OSError, ...
        raise InputFileError(path, f"not a readable .npz archive ({exc})") from None


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """The YAML document in ``path`` (safe loader); InputFileError naming the problem."""
    import yaml

    path = Path(path)
    _check_file(path)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputFileError(path, "not UTF-8 text, so not YAML") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise InputFileError(path, f"not valid YAML ({where}{problem})") from None
