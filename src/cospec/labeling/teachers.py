"""Simulated teachers that make mistakes: the oracle's answers, some of them flipped.

They measure how the loop copes with wrong labels, like B-Pref's "mistake" teacher. A
:class:`NoisyOracleLabeler` finds the true label as :class:`~cospec.labeling.OracleLabeler`
does (the true formula's robustness > 0 means safe) and then flips it with a probability:

- ``mode="uniform"``: probability ``p`` for every trace;
- ``mode="boundary"``: ``p_i = min(0.5, c * exp(-|rho_i| / scale))``, where ``rho_i`` is the
  trace's true robustness, ``scale`` defaults to the batch's median ``|rho|`` (1.0 if that is 0)
  and ``c`` is solved so that the mean of ``p_i`` over the batch is ``p``, the clip at 0.5
  included. People misjudge near misses, not gross violations.

Every draw comes from ``numpy.random.default_rng(SeedSequence([seed, fingerprint, k]))``: the
trace's data (:func:`trace_fingerprint`) and ``k``, how many times this teacher was asked about
that trace before. The same questions get the same answers whatever the batch order, and a
resumed run that restores :meth:`NoisyOracleLabeler.state_dict` goes on exactly as an
uninterrupted one would.
"""

from __future__ import annotations

import hashlib
import json
import math
from numbers import Integral, Real
from typing import TYPE_CHECKING, Any

import numpy as np

from cospec.labeling.oracle import OracleLabeler

if TYPE_CHECKING:
    from cospec.labeling.protocol import LabelContext
    from cospec.stl import Formula
    from cospec.traces import TraceSet

__all__ = ["MODES", "NoisyOracleLabeler", "boundary_flip_probabilities", "trace_fingerprint"]

#: The ways a simulated teacher spreads its mistakes.
MODES = ("uniform", "boundary")
#: The format tag of :meth:`NoisyOracleLabeler.state_dict`.
STATE_FORMAT = "cospec.noisy_oracle"
STATE_VERSION = 1


def trace_fingerprint(traces: TraceSet, index: int) -> str:
    """16 hex digits identifying one trace: its signal names, length and valid samples."""
    length = int(traces.lengths[index])
    h = hashlib.sha256()
    h.update(json.dumps(list(traces.signals)).encode())
    h.update(np.int64(length).tobytes())
    h.update(np.ascontiguousarray(traces.traces[index, :length], dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def _solve_c(w: np.ndarray, target: float, cap: float) -> float:
    """The ``c`` with ``mean(min(cap, c * w)) == target`` (w >= 0); ``inf`` when out of reach."""
    n = len(w)
    if target <= 0 or n == 0:
        return 0.0
    ws = np.sort(w)[::-1]  # largest first: these are clipped first as c grows
    if cap * np.count_nonzero(ws > 0) <= target * n:
        return math.inf
    tail = np.cumsum(ws[::-1])[::-1]  # tail[k] = sum of ws[k:]
    for k in range(n):  # k = how many are clipped
        if tail[k] <= 0:
            break
        c = (target * n - cap * k) / tail[k]
        if c * ws[k] <= cap and (k == 0 or c * ws[k - 1] >= cap):
            return float(c)
    return math.inf  # not reached: the feasibility check above covers it


def boundary_flip_probabilities(
    rho: np.ndarray, p: float, scale: float | None = None
) -> tuple[np.ndarray, float]:
    """``p_i = min(0.5, c * exp(-|rho_i| / scale))`` with mean ``p``, and the scale used.

    ``scale`` defaults to the median ``|rho|`` of the finite robustness values (1.0 if that is 0
    or there are none). ``c`` accounts for the clip, so the mean is ``p`` exactly, except where no
    ``c`` reaches it: with traces of infinite or undefined robustness (weight 0), the mean is at
    most 0.5 times the share of the others.
    """
    a = np.abs(np.asarray(rho, dtype=np.float64))
    a = np.where(np.isfinite(a), a, np.inf)
    if scale is None:
        finite = a[np.isfinite(a)]
        scale = float(np.median(finite)) if finite.size else 0.0
        if not scale > 0:
            scale = 1.0
    w = np.exp(-a / scale)
    c = _solve_c(w, float(p), 0.5)
    if math.isinf(c):
        probs = np.where(w > 0, 0.5, 0.0)
    else:
        probs = np.minimum(0.5, c * w)
    return probs, float(scale)


def _check_p(p: Any) -> float:
    if isinstance(p, bool) or not isinstance(p, Real) or not 0.0 <= float(p) <= 0.5:
        raise ValueError(f"p must be a number in [0, 0.5], got {p!r}")
    return float(p)


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, Integral) or int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class NoisyOracleLabeler:
    """The oracle's answers, each flipped with a probability (a simulated, fallible teacher).

    ``p``: the mean probability of a wrong answer, in [0, 0.5]. ``mode``: "uniform" (every trace
    ``p``) or "boundary" (mistakes concentrated on traces of small ``|robustness|``; ``scale`` the
    robustness at which the chance falls by a factor e, by default the batch's median
    ``|robustness|``). ``stubborn``: asked again about a trace, repeat the first answer (else
    answer afresh, so a mistake is a slip). ``seed``: a non-negative integer.

    ``log`` holds one dict per trace asked: ``fingerprint``, ``ask`` (0 for the first time this
    teacher was asked about that trace), ``robustness``, ``true``, ``given``, ``flipped`` (given
    differs from true) and ``p_flip`` (the flip probability of the answer given).
    """

    name = "noisy-oracle"

    def __init__(
        self,
        formula: Formula,
        p: float = 0.1,
        mode: str = "uniform",
        scale: float | None = None,
        stubborn: bool = False,
        seed: int = 0,
    ) -> None:
        self._oracle = OracleLabeler(formula)  # checks the formula: given and bound
        self.formula = formula
        self.p = _check_p(p)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
        self.mode = mode
        if scale is not None:
            if (
                isinstance(scale, bool)
                or not isinstance(scale, Real)
                or not math.isfinite(float(scale))
                or not float(scale) > 0
            ):
                raise ValueError(f"scale must be a positive number, got {scale!r}")
            scale = float(scale)
        self.scale = scale
        if not isinstance(stubborn, bool | np.bool_):
            raise ValueError(f"stubborn must be True or False, got {stubborn!r}")
        self.stubborn = bool(stubborn)
        self.seed = _check_seed(seed)
        self._asked: dict[str, int] = {}  # fingerprint -> times asked
        self._first: dict[str, list] = {}  # fingerprint -> [given label, its p_flip]
        self.log: list[dict[str, Any]] = []

    # -- answers ----------------------------------------------------------------------------
    def flip_probabilities(self, traces: TraceSet) -> np.ndarray:
        """The probability of a wrong answer for each trace of this batch (asked afresh)."""
        if len(traces) == 0:
            return np.zeros(0)
        rho = self._robustness(traces)
        return self._probabilities(rho)

    def _robustness(self, traces: TraceSet) -> np.ndarray:
        from cospec.stl import robustness

        return np.asarray(
            robustness(self.formula, traces.traces, lengths=traces.lengths), dtype=np.float64
        ).reshape(len(traces))

    def _probabilities(self, rho: np.ndarray) -> np.ndarray:
        if self.mode == "uniform":
            return np.full(len(rho), self.p)
        return boundary_flip_probabilities(rho, self.p, self.scale)[0]

    def _draw(self, fp: str, k: int) -> float:
        seq = np.random.SeedSequence([self.seed, int(fp, 16), k])
        return float(np.random.default_rng(seq).random())

    def label(self, traces: TraceSet, context: LabelContext | None = None) -> np.ndarray:
        """A bool array, True = safe: the true label, flipped where the teacher errs."""
        n = len(traces)
        if n == 0:
            return np.zeros(0, dtype=bool)
        rho = self._robustness(traces)
        true = rho > 0  # the oracle's rule (stl.satisfied)
        probs = self._probabilities(rho)
        given = np.empty(n, dtype=bool)
        for i in range(n):
            fp = trace_fingerprint(traces, i)
            k = self._asked.get(fp, 0)
            self._asked[fp] = k + 1
            if self.stubborn and fp in self._first:
                answer, p_flip = bool(self._first[fp][0]), float(self._first[fp][1])
            else:
                p_flip = float(probs[i])
                answer = bool(true[i]) != (self._draw(fp, k) < p_flip)
                if fp not in self._first:
                    self._first[fp] = [answer, p_flip]
            given[i] = answer
            r = float(rho[i])
            self.log.append(
                {
                    "fingerprint": fp,
                    "ask": k,
                    "robustness": r if math.isfinite(r) else None,
                    "true": bool(true[i]),
                    "given": answer,
                    "flipped": answer != bool(true[i]),
                    "p_flip": p_flip,
                }
            )
        return given

    # -- counts -----------------------------------------------------------------------------
    @property
    def n_asked(self) -> int:
        """How many answers this teacher gave (a trace asked twice counts twice)."""
        return len(self.log)

    @property
    def n_wrong(self) -> int:
        """How many of those answers were wrong."""
        return sum(1 for entry in self.log if entry["flipped"])

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Plain JSON-able state: settings, per-trace ask counts and first answers, the log."""
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "settings": {
                "p": self.p,
                "mode": self.mode,
                "scale": self.scale,
                "stubborn": self.stubborn,
                "seed": self.seed,
            },
            "asked": dict(self._asked),
            "first": {fp: {"given": g, "p_flip": pf} for fp, (g, pf) in self._first.items()},
            "log": [dict(entry) for entry in self.log],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned; ValueError naming what does not fit.

        The state must come from a teacher with the same seed (else the answers would not
        continue); the other settings are this teacher's own.
        """
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise ValueError(f"state is not a {STATE_FORMAT} state")
        if state.get("version") != STATE_VERSION:
            raise ValueError(
                f"state has version {state.get('version')!r}; expected {STATE_VERSION}"
            )
        settings = state.get("settings", {})
        if not isinstance(settings, dict) or settings.get("seed") != self.seed:
            raise ValueError(
                f"state comes from a teacher with seed {settings.get('seed')!r}, this one has "
                f"seed {self.seed}"
            )
        asked, first, log = state.get("asked", {}), state.get("first", {}), state.get("log", [])
        if not isinstance(asked, dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in asked.values()
        ):
            raise ValueError("state's 'asked' must map fingerprints to non-negative integers")
        if not isinstance(first, dict) or not all(
            isinstance(v, dict) and isinstance(v.get("given"), bool) for v in first.values()
        ):
            raise ValueError("state's 'first' must map fingerprints to {'given': bool, 'p_flip'}")
        if not isinstance(log, list) or not all(isinstance(e, dict) for e in log):
            raise ValueError("state's 'log' must be a list of dicts")
        for fp in (*asked, *first):
            try:
                int(fp, 16)
            except (TypeError, ValueError):
                raise ValueError(f"state holds a malformed fingerprint {fp!r}") from None
        self._asked = {str(fp): int(v) for fp, v in asked.items()}
        self._first = {
            str(fp): [bool(v["given"]), float(v.get("p_flip", 0.0))] for fp, v in first.items()
        }
        self.log = [dict(entry) for entry in log]
