"""The paper's initial data set: a few safe and unsafe "historical" traces per case.

The paper starts from 10 safe and 10 unsafe traces picked by an expert from earlier runs.
Here they are made by running simple open-loop policies and keeping traces until the oracle
has labelled enough of each kind. Three policy kinds, drawn in turn (and, once one kind of
trace is complete, preferring the kind that has produced the missing label most often):

- ``noise``: independent uniform actions, scaled by an amplitude drawn log-uniformly from
  [0.03, 1] (small amplitudes keep the point robot near its start);
- ``constant``: one random action held for the whole episode, plus small Gaussian noise;
- ``gait``: a bang-bang periodic action per dimension, ``sign(sin(w t + phi_j))``, with
  w drawn from [0.3, 1.6] rad/step and a random phase per dimension (on the half cheetah
  about 40% of these gaits exceed its speed limit within 1000 steps).

Random noise keeps the point robot near its start and the cheetah slow (safe traces);
constant actions drive the point robot along arcs through walls and hazards, and some gaits
make the cheetah run faster than its limit (unsafe traces). A trace holds the signals after
each step (``episode_length`` samples; the reset state is not included).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from cospec.envs.cases import Case, get_case
from cospec.errors import CospecError

if TYPE_CHECKING:
    from cospec.traces import TraceSet

__all__ = ["initial_traces", "InitialTracesError", "POLICY_KINDS"]

POLICY_KINDS = ("noise", "constant", "gait")


class InitialTracesError(CospecError):
    """Not enough safe or unsafe traces were found within the episode budget."""


def _policy(
    kind: str, rng: np.random.Generator, low: np.ndarray, high: np.ndarray
) -> tuple[Callable[[int], np.ndarray], dict[str, Any]]:
    """An open-loop policy ``t -> action`` of one kind, and its parameters for provenance."""
    dim = low.shape[0]
    mid, half = (high + low) / 2.0, (high - low) / 2.0

    def scale(u: np.ndarray) -> np.ndarray:
        return np.clip(mid + half * u, low, high)

    if kind == "noise":
        amp = float(np.exp(rng.uniform(np.log(0.03), 0.0)))  # log-uniform in [0.03, 1]
        return (lambda t: scale(amp * rng.uniform(-1.0, 1.0, dim))), {"amplitude": amp}
    if kind == "constant":
        a = rng.uniform(-1.0, 1.0, dim)
        return (lambda t: scale(a + 0.1 * rng.standard_normal(dim))), {"action": a.tolist()}
    if kind == "gait":
        w = float(rng.uniform(0.3, 1.6))
        phase = rng.uniform(0.0, 2.0 * np.pi, dim)
        return (lambda t: scale(np.sign(np.sin(w * t + phase)))), {
            "omega": w,
            "phase": phase.tolist(),
        }
    raise ValueError(f"unknown policy kind {kind!r}; known: {POLICY_KINDS}")


def _rollout(env: Any, policy: Callable[[int], np.ndarray], steps: int) -> np.ndarray:
    env.reset()
    out = []
    for t in range(steps):
        _, _, terminated, truncated, info = env.step(policy(t))
        out.append(info["signal"])
        if terminated or truncated:
            break
    return np.asarray(out, dtype=np.float64)


def _choose_kind(
    episode: int, need_safe: bool, need_unsafe: bool, found: dict[str, list[int]]
) -> str:
    """Round robin while both kinds are wanted; else the kind best at finding the missing one."""
    if need_safe and need_unsafe:
        return POLICY_KINDS[episode % len(POLICY_KINDS)]
    col = 0 if need_safe else 1

    def rate(kind: str) -> float:
        safe, unsafe = found[kind]
        return ((safe, unsafe)[col] + 1.0) / (safe + unsafe + 2.0)

    return max(POLICY_KINDS, key=lambda k: (rate(k), -POLICY_KINDS.index(k)))


def initial_traces(
    case: str | os.PathLike[str] | Case,
    n_safe: int = 10,
    n_unsafe: int = 10,
    seed: int = 0,
    max_episodes: int = 200,
    progress: bool = False,
    allow_short: bool = False,
) -> TraceSet:
    """``n_safe`` safe then ``n_unsafe`` unsafe traces of simple policies, labelled by the oracle.

    Raises :class:`InitialTracesError` when ``max_episodes`` episodes do not give enough of
    one kind (``allow_short``: returns what they gave instead). Deterministic for a given seed.
    """
    from cospec.envs.make import make
    from cospec.envs.oracle import oracle_labels
    from cospec.traces import TraceSet

    case = get_case(case)
    for name, value in (("n_safe", n_safe), ("n_unsafe", n_unsafe), ("max_episodes", max_episodes)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    case.true_formula()  # fail early, with a clear message, when the case has no truth
    rng = np.random.default_rng(seed)
    env = make(case, seed=seed)
    low = np.asarray(env.action_space.low, dtype=np.float64)
    high = np.asarray(env.action_space.high, dtype=np.float64)
    kept: dict[bool, list[tuple[np.ndarray, dict[str, Any]]]] = {True: [], False: []}
    found = {k: [0, 0] for k in POLICY_KINDS}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_safe + n_unsafe, desc=f"initial traces ({case.name})", unit="trace")
    episode = 0
    try:
        while (len(kept[True]) < n_safe or len(kept[False]) < n_unsafe) and episode < max_episodes:
            need_safe, need_unsafe = len(kept[True]) < n_safe, len(kept[False]) < n_unsafe
            kind = _choose_kind(episode, need_safe, need_unsafe, found)
            policy, params = _policy(kind, rng, low, high)
            trace = _rollout(env, policy, case.episode_length)
            safe = bool(oracle_labels(case, trace[None])[0])
            found[kind][0 if safe else 1] += 1
            wanted = n_safe if safe else n_unsafe
            if len(kept[safe]) < wanted:
                prov = {"source": "initial", "iteration": None, "labeler": "oracle",
                        "policy": kind, "policy_params": params, "seed": seed,
                        "episode": episode}  # fmt: skip
                kept[safe].append((trace, prov))
                if bar is not None:
                    bar.update(1)
            episode += 1
    finally:
        env.close()
        if bar is not None:
            bar.close()
    if (len(kept[True]) < n_safe or len(kept[False]) < n_unsafe) and not allow_short:
        steps = episode * case.episode_length
        raise InitialTracesError(
            f"initial_traces(case {case.name!r}): found {len(kept[True])}/{n_safe} safe and "
            f"{len(kept[False])}/{n_unsafe} unsafe traces in {episode} episodes (up to {steps} "
            "steps); raise max_episodes or bring your own labelled traces"
        )
    items = kept[True] + kept[False]
    labels = np.array([1] * len(kept[True]) + [0] * len(kept[False]), dtype=np.int8)
    if not items:
        return TraceSet(case.signals, np.zeros((0, 1, len(case.signals))), labels=labels)
    return TraceSet(
        case.signals,
        [t for t, _ in items],
        labels=labels,
        provenance=[p for _, p in items],
    )
