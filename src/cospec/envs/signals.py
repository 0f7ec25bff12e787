"""Reading a case's signals from a live environment.

A signal source is a string, one of

- ``"task.agent.pos[0]"``: a dotted attribute path on ``env.unwrapped``, each part optionally
  followed by integer indices (``[0]``, ``[1][2]``); properties are re-read at every step;
- ``"info:x_velocity"`` or ``"info:obs_part[3]"``: a key of the step's ``info`` dict.

Info keys usually do not exist at reset, so an info source may name a second source to use at
reset (``reset_source``): another attribute path, or a number such as ``"0.0"``.

Imports numpy only.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cospec.errors import ConfigError

__all__ = ["SignalSource", "parse_source", "SignalReader"]

_PART_RE = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*)((?:\[-?\d+\])*)$")
_INDEX_RE = re.compile(r"\[(-?\d+)\]")
_SCALARS = (float, np.floating, int, np.integer)
_NUMBER_RE = re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$")


@dataclass(frozen=True)
class SignalSource:
    """A parsed source: where (``"attr"``, ``"info"`` or ``"const"``), path parts, value."""

    kind: str
    text: str
    base: tuple[tuple[str, tuple[int, ...]], ...] = ()  # attribute parts with their indices
    key: str = ""  # info key
    index: tuple[int, ...] = ()  # indices applied to the info value
    value: float = 0.0  # constant


def _parse_part(part: str, text: str, what: str) -> tuple[str, tuple[int, ...]]:
    m = _PART_RE.match(part)
    if m is None:
        raise ConfigError(
            f"{what}: cannot read {text!r}; expected a dotted attribute path such as "
            "'task.agent.pos[0]', 'info:x_velocity', or a number"
        )
    return m.group(1), tuple(int(i) for i in _INDEX_RE.findall(m.group(2)))


def parse_source(text: str, what: str = "signal source") -> SignalSource:
    """Parse a source string; ``what`` names the config field in error messages."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"{what} must be a non-empty string, got {text!r}")
    text = text.strip()
    if _NUMBER_RE.match(text):
        return SignalSource("const", text, value=float(text))
    if text.startswith("info:"):
        key, index = _parse_part(text[5:].strip(), text, what)
        return SignalSource("info", text, key=key, index=index)
    parts = tuple(_parse_part(p.strip(), text, what) for p in text.split("."))
    return SignalSource("attr", text, base=parts)


def _index(value: Any, index: tuple[int, ...]) -> Any:
    for i in index:
        value = value[i]
    return value


def _attr_getter(source: SignalSource) -> Callable[[Any], Any]:
    """A function of the unwrapped env returning the value of the path up to its last index."""
    parts = source.base

    def get(root: Any) -> Any:
        value = root
        for name, index in parts:
            value = _index(getattr(value, name), index)
        return value

    return get


class SignalReader:
    """Reads named signals as a float64 vector, at reset and after each step."""

    def __init__(
        self,
        names: Sequence[str],
        sources: Sequence[str],
        reset_sources: Sequence[str | None] | None = None,
    ) -> None:
        names = tuple(names)
        if len(sources) != len(names):
            raise ConfigError(
                f"signals: {len(names)} names but {len(sources)} sources; give one source each"
            )
        reset_sources = tuple(reset_sources or (None,) * len(names))
        if len(reset_sources) != len(names):
            raise ConfigError(f"signals: {len(reset_sources)} reset sources for {len(names)}")
        self.names = names
        self.step_sources = tuple(
            parse_source(s, f"signal {n!r} source") for n, s in zip(names, sources)
        )
        self.reset_sources = tuple(
            st if r is None else parse_source(r, f"signal {n!r} at_reset")
            for n, st, r in zip(names, self.step_sources, reset_sources)
        )
        self._step = self._plan(self.step_sources)
        self._reset = self._plan(self.reset_sources)

    @staticmethod
    def _plan(sources: Sequence[SignalSource]) -> list[tuple[Any, ...]]:
        """Group attribute sources by their path minus the last index: one read per group."""
        plan: list[tuple[Any, ...]] = []
        groups: dict[tuple, int] = {}
        for i, src in enumerate(sources):
            if src.kind == "attr":
                *head, (last, idx) = src.base
                if idx:
                    group_key = (*head, (last, idx[:-1]))
                    tail = idx[-1:]
                else:
                    group_key = src.base
                    tail = ()
                if group_key not in groups:
                    groups[group_key] = len(plan)
                    plan.append(("attr", _attr_getter(SignalSource("attr", "", group_key)), []))
                plan[groups[group_key]][2].append((i, tail, src.text))
            else:
                plan.append((src.kind, src, [(i, src.index, src.text)]))
        return plan

    def _read(self, plan: list[tuple[Any, ...]], env: Any, info: Mapping[str, Any]) -> np.ndarray:
        out = np.empty(len(self.names), dtype=np.float64)
        for kind, how, targets in plan:
            if kind == "attr":
                try:
                    value = how(env)
                except (AttributeError, IndexError, TypeError, KeyError) as exc:
                    raise ConfigError(
                        f"signal source {targets[0][2]!r} cannot be read from "
                        f"{type(env).__name__}: {exc}"
                    ) from exc
                for i, tail, text in targets:
                    out[i] = self._as_float(_index(value, tail), text)
            elif kind == "info":
                src = how
                if src.key not in info:
                    name = self.names[targets[0][0]]
                    raise ConfigError(
                        f"signal {name!r} reads info[{src.key!r}], which this env's info lacks "
                        f"(keys: {sorted(info)}); at reset give the signal an at_reset source"
                    )
                i, tail, text = targets[0]
                out[i] = self._as_float(_index(info[src.key], tail), text)
            else:
                out[targets[0][0]] = how.value
        return out

    @staticmethod
    def _as_float(value: Any, text: str) -> float:
        if isinstance(value, _SCALARS):  # the common, fast case
            return float(value)
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != ():
            raise ConfigError(
                f"signal source {text!r} gives an array of shape {arr.shape}, not a number; "
                "add an index such as [0]"
            )
        return float(arr)

    def at_reset(self, env: Any, info: Mapping[str, Any]) -> np.ndarray:
        """The signal vector right after ``reset`` (``env`` is the unwrapped env)."""
        return self._read(self._reset, env, info)

    def at_step(self, env: Any, info: Mapping[str, Any]) -> np.ndarray:
        """The signal vector after a step."""
        return self._read(self._step, env, info)
