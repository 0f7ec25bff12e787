"""Labelled trace sets: signals over time, a safe/unsafe label and provenance per trace.

A :class:`TraceSet` holds ``n`` traces of up to ``T`` steps over named signals as one float64
array ``(n, T, S)``. Shorter traces are padded by repeating their last valid sample, so a
formula of the form ``G(...)`` evaluated on the padded array gives the same robustness as on the
trace alone; ``lengths`` keeps the true lengths. Labels are int8: 1 safe, 0 unsafe, -1 not
labelled. Sets are saved as ``NAME.npz`` (the data, self-contained) plus ``NAME.json`` (a
human-readable summary and the provenance), both written atomically.

Imports numpy only.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cospec.errors import InputFileError
from cospec.fileio import atomic_write, json_default, read_npz, write_json

__all__ = ["TraceSet", "load_paper_traces", "SAFE", "UNSAFE", "UNLABELLED"]

SAFE = 1
UNSAFE = 0
UNLABELLED = -1

FORMAT = "cospec.traceset"
FORMAT_VERSION = 1
_NPZ_KEYS = ("format", "signals", "traces", "lengths", "labels", "provenance")


def _default_provenance() -> dict[str, Any]:
    return {"source": "unknown", "iteration": None, "labeler": None}


def _check_signals(signals: Any) -> tuple[str, ...]:
    if isinstance(signals, str):
        raise ValueError(f"signals must be a sequence of names, not the string {signals!r}")
    names = tuple(str(s) for s in signals)
    if not names:
        raise ValueError("signals must name at least one signal")
    if any(not s for s in names):
        raise ValueError(f"signals contains an empty name: {names}")
    dupes = sorted({s for s in names if names.count(s) > 1})
    if dupes:
        raise ValueError(f"signals contains duplicate names {dupes}")
    return names


def _stack_ragged(items: Sequence[Any], n_signals: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack a list of (T_i, S) arrays into (n, max T, S) with last-sample padding."""
    arrays = []
    for i, a in enumerate(items):
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != n_signals or a.shape[0] == 0:
            raise ValueError(
                f"trace {i} has shape {a.shape}; expected (T, {n_signals}) with T >= 1"
            )
        arrays.append(a)
    lengths = np.array([a.shape[0] for a in arrays], dtype=np.int64)
    T = int(lengths.max()) if len(arrays) else 1
    out = np.empty((len(arrays), T, n_signals), dtype=np.float64)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
        out[i, a.shape[0] :] = a[-1]
    return out, lengths


def _as_labels(labels: Any, n: int) -> np.ndarray:
    if labels is None:
        return np.full(n, UNLABELLED, dtype=np.int8)
    arr = np.asarray(labels)
    if arr.shape != (n,):
        raise ValueError(f"labels has shape {arr.shape}; expected ({n},), one per trace")
    if arr.dtype == bool:
        return arr.astype(np.int8)
    if not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"labels must be bool or ints in {{-1, 0, 1}}, got dtype {arr.dtype}")
    bad = ~np.isin(arr, (UNLABELLED, UNSAFE, SAFE))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"labels must be 1 (safe), 0 (unsafe) or -1 (not labelled); trace {i} has {arr[i]}"
        )
    return arr.astype(np.int8)


def _as_provenance(provenance: Any, n: int) -> list[dict[str, Any]]:
    if provenance is None:
        return [_default_provenance() for _ in range(n)]
    if isinstance(provenance, Mapping):
        return [{**_default_provenance(), **dict(provenance)} for _ in range(n)]
    items = list(provenance)
    if len(items) != n:
        raise ValueError(f"provenance has {len(items)} entries; expected {n}, one per trace")
    out = []
    for i, p in enumerate(items):
        if not isinstance(p, Mapping):
            raise ValueError(f"provenance[{i}] must be a dict, got {type(p).__name__}")
        out.append({**_default_provenance(), **dict(p)})
    return out


class TraceSet:
    """An immutable-by-convention set of traces with labels and provenance."""

    def __init__(
        self,
        signals: Sequence[str],
        traces: Any,
        labels: Any = None,
        lengths: Any = None,
        provenance: Any = None,
    ) -> None:
        self.signals: tuple[str, ...] = _check_signals(signals)
        S = len(self.signals)
        if isinstance(traces, np.ndarray) or (
            not isinstance(traces, list | tuple) and hasattr(traces, "__array__")
        ):
            arr = np.array(traces, dtype=np.float64)  # a private copy
            if arr.ndim == 2 and arr.shape[0] == 0:
                arr = arr.reshape(0, 1, S)
            if arr.ndim != 3:
                raise ValueError(f"traces has shape {arr.shape}; expected (n, T, {S})")
            if arr.shape[2] != S:
                raise ValueError(
                    f"traces has {arr.shape[2]} signals in its last axis but signals names "
                    f"{S}: {self.signals}"
                )
            if arr.shape[1] == 0:
                raise ValueError("traces must have at least one time step (T >= 1)")
            if lengths is None:
                lens = np.full(arr.shape[0], arr.shape[1], dtype=np.int64)
            else:
                lens = np.asarray(lengths)
                if lens.shape != (arr.shape[0],) or not np.issubdtype(lens.dtype, np.integer):
                    raise ValueError(
                        f"lengths must be {arr.shape[0]} integers, one per trace; got "
                        f"shape {lens.shape} dtype {lens.dtype}"
                    )
                lens = lens.astype(np.int64)
                bad = (lens < 1) | (lens > arr.shape[1])
                if bad.any():
                    i = int(np.flatnonzero(bad)[0])
                    raise ValueError(
                        f"lengths[{i}] = {lens[i]} is outside 1..T = 1..{arr.shape[1]}"
                    )
        else:
            if lengths is not None:
                raise ValueError("lengths must not be given with a list of traces; they are taken")
            arr, lens = _stack_ragged(list(traces), S)
        n = arr.shape[0]
        for i in np.flatnonzero(lens < arr.shape[1]):  # normalise padding
            arr[i, lens[i] :] = arr[i, lens[i] - 1]
        finite = np.isfinite(arr).all(axis=(1, 2))
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise ValueError(f"trace {i} contains NaN or infinite values")
        self.traces: np.ndarray = arr
        self.lengths: np.ndarray = lens
        self.labels: np.ndarray = _as_labels(labels, n)
        self.provenance: list[dict[str, Any]] = _as_provenance(provenance, n)

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return int(self.traces.shape[0])

    def __repr__(self) -> str:
        return (
            f"TraceSet(n={len(self)}, T={self.T}, signals={self.signals}, safe={self.n_safe}, "
            f"unsafe={self.n_unsafe}, unlabelled={len(self) - self.n_safe - self.n_unsafe})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TraceSet):
            return NotImplemented
        return (
            self.signals == other.signals
            and self.traces.shape == other.traces.shape
            and np.array_equal(self.traces, other.traces)
            and np.array_equal(self.lengths, other.lengths)
            and np.array_equal(self.labels, other.labels)
            and self.provenance == other.provenance
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def T(self) -> int:
        """Number of time steps of the (padded) array."""
        return int(self.traces.shape[1])

    @property
    def n_safe(self) -> int:
        """Number of traces labelled safe."""
        return int(np.count_nonzero(self.labels == SAFE))

    @property
    def n_unsafe(self) -> int:
        """Number of traces labelled unsafe."""
        return int(np.count_nonzero(self.labels == UNSAFE))

    @property
    def n_labelled(self) -> int:
        """Number of labelled traces."""
        return self.n_safe + self.n_unsafe

    @property
    def safe_fraction(self) -> float:
        """Safe traces over labelled traces (the paper's alpha); NaN when none is labelled."""
        n = self.n_labelled
        return float(self.n_safe / n) if n else float("nan")

    def signal(self, name: str) -> np.ndarray:
        """The (n, T) values of one signal."""
        try:
            j = self.signals.index(name)
        except ValueError:
            raise KeyError(f"no signal {name!r}; this set has {self.signals}") from None
        return self.traces[:, :, j]

    # --------------------------------------------------------------- selection
    def select(self, which: Any) -> TraceSet:
        """A new set with the traces chosen by a boolean mask or an index sequence."""
        idx = np.asarray(which)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"mask has shape {idx.shape}; expected ({len(self)},)")
            idx = np.flatnonzero(idx)
        elif idx.size == 0:
            idx = np.zeros(0, dtype=np.int64)
        elif not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"select takes a boolean mask or integer indices, got {idx.dtype}")
        idx = idx.reshape(-1)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise IndexError(f"index out of range for a set of {len(self)} traces")
        sub = TraceSet.__new__(TraceSet)
        sub.signals = self.signals
        sub.traces = self.traces[idx].copy()
        sub.lengths = self.lengths[idx].copy()
        sub.labels = self.labels[idx].copy()
        sub.provenance = [dict(self.provenance[int(i)]) for i in idx]
        return sub

    @property
    def safe(self) -> TraceSet:
        """The traces labelled safe."""
        return self.select(self.labels == SAFE)

    @property
    def unsafe(self) -> TraceSet:
        """The traces labelled unsafe."""
        return self.select(self.labels == UNSAFE)

    @property
    def labelled(self) -> TraceSet:
        """The traces that carry a label."""
        return self.select(self.labels != UNLABELLED)

    def with_labels(self, labels: Any, labeler: str | None = "oracle") -> TraceSet:
        """A new set with these labels (bool or 1/0/-1), provenance noting who labelled."""
        new = self.select(np.arange(len(self)))
        new.labels = _as_labels(labels, len(self))
        for p, lab in zip(new.provenance, new.labels):
            p["labeler"] = None if lab == UNLABELLED else labeler
        return new

    # ------------------------------------------------------------ combination
    @classmethod
    def concat(cls, sets: Iterable[TraceSet]) -> TraceSet:
        """One set holding all traces in order, padded to the longest T."""
        sets = list(sets)
        if not sets:
            raise ValueError("concat needs at least one TraceSet")
        signals = sets[0].signals
        for k, s in enumerate(sets):
            if not isinstance(s, TraceSet):
                raise TypeError(f"concat item {k} is a {type(s).__name__}, not a TraceSet")
            if s.signals != signals:
                raise ValueError(
                    f"cannot concatenate sets with different signals: {signals} vs {s.signals}"
                )
        T = max(s.T for s in sets)
        parts = []
        for s in sets:
            arr = s.traces
            if s.T < T:
                pad = np.repeat(arr[:, -1:, :], T - s.T, axis=1)
                arr = np.concatenate([arr, pad], axis=1)
            parts.append(arr)
        out = cls.__new__(cls)
        out.signals = signals
        out.traces = np.concatenate(parts, axis=0)
        out.lengths = np.concatenate([s.lengths for s in sets])
        out.labels = np.concatenate([s.labels for s in sets]).astype(np.int8)
        out.provenance = [dict(p) for s in sets for p in s.provenance]
        return out

    def append(self, other: TraceSet) -> TraceSet:
        """A new set: these traces followed by ``other``'s."""
        return TraceSet.concat([self, other])

    # -------------------------------------------------------------- save/load
    def summary(self) -> dict[str, Any]:
        """Counts and names, as written to the JSON sidecar."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_traces": len(self),
            "T": self.T,
            "signals": list(self.signals),
            "n_safe": self.n_safe,
            "n_unsafe": self.n_unsafe,
            "n_unlabelled": len(self) - self.n_labelled,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``path`` (.npz added if missing) and its .json sidecar atomically."""
        npz_path = _npz_path(path)
        npz_path.parent.mkdir(parents=True, exist_ok=True)
        prov_json = json.dumps(self.provenance, default=json_default)
        payload = {
            "format": np.array(f"{FORMAT}/{FORMAT_VERSION}"),
            "signals": np.array(self.signals, dtype=str),
            "traces": self.traces,
            "lengths": self.lengths,
            "labels": self.labels,
            "provenance": np.array(prov_json),
        }
        side = {**self.summary(), "data": npz_path.name, "provenance": self.provenance}
        atomic_write(npz_path, lambda f: np.savez_compressed(f, **payload))
        write_json(npz_path.with_suffix(".json"), side, indent=1)
        return npz_path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TraceSet:
        """Read a set written by :meth:`save`; says what is wrong with a bad file."""
        npz_path = _npz_path(path)
        data = read_npz(npz_path)
        if "safe" in data and "unsafe" in data and "traces" not in data:
            raise InputFileError(
                npz_path,
                "in the paper's format (arrays safe/unsafe), not a cospec trace set; "
                "read it with cospec.traces.load_paper_traces (cospec fit: --paper --oracle)",
            )
        missing = [k for k in _NPZ_KEYS if k not in data]
        if missing:
            raise InputFileError(npz_path, f"not a cospec trace set: missing arrays {missing}")
        fmt = str(data["format"])
        if fmt != f"{FORMAT}/{FORMAT_VERSION}":
            raise InputFileError(
                npz_path, f"has format {fmt!r}; expected {FORMAT}/{FORMAT_VERSION}"
            )
        signals = [str(s) for s in data["signals"].reshape(-1)]
        traces = data["traces"]
        if traces.ndim != 3 or traces.shape[2] != len(signals):
            raise InputFileError(
                npz_path,
                f"traces shape {traces.shape} does not match {len(signals)} signal names {signals}",
            )
        try:
            provenance = json.loads(str(data["provenance"]))
        except json.JSONDecodeError as exc:
            raise InputFileError(npz_path, f"provenance is not valid JSON ({exc})") from None
        try:
            return cls(signals, traces, data["labels"], data["lengths"], provenance)
        except ValueError as exc:
            raise InputFileError(npz_path, str(exc)) from None


def _npz_path(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")


def load_paper_traces(path: str | os.PathLike[str], source: str = "paper") -> TraceSet:
    """Read one of the paper's trace files (keys safe, unsafe, signals) as an unlabelled set.

    The authors' safe/unsafe split is not the ground truth, so it is kept only in provenance
    (``paper_split``, ``paper_index``); label the set with a labeler before fitting.
    """
    p = Path(path)
    z = read_npz(p)
    missing = [k for k in ("safe", "unsafe", "signals") if k not in z]
    if missing:
        raise InputFileError(
            p, f"lacks the arrays {missing}; the paper's files hold safe, unsafe, signals"
        )
    safe, unsafe = z["safe"], z["unsafe"]
    signals = [str(s) for s in z["signals"].reshape(-1)]
    for key, arr in (("safe", safe), ("unsafe", unsafe)):
        if arr.ndim != 3 or arr.shape[2] != len(signals):
            raise InputFileError(p, f"{key} has shape {arr.shape}; expected (n, T, {len(signals)})")
    if safe.shape[1] != unsafe.shape[1]:
        parts = [TraceSet(signals, safe), TraceSet(signals, unsafe)]
        traces = TraceSet.concat(parts)
        arr, lens = traces.traces, traces.lengths
    else:
        arr = np.concatenate([safe, unsafe], axis=0)
        lens = None
    prov = [
        {"source": source, "iteration": None, "labeler": None, "file": p.name,
         "paper_split": split, "paper_index": i}
        for split, k in (("safe", len(safe)), ("unsafe", len(unsafe)))
        for i in range(k)
    ]  # fmt: skip
    return TraceSet(signals, arr, labels=None, lengths=lens, provenance=prov)
