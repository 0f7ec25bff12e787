"""Initial traces from a learner's history, where simple policies give only one kind.

The paper's initial data are traces an expert picked from historical runs. cospec makes them
with simple open-loop policies (cospec.envs.initial), but on some tasks those never break the
constraint (a walker that falls before it reaches its speed limit) or never keep it. Then
:func:`learner_traces` plays the historical run: plain TD3, which ignores the constraint, trains
in chunks, and after each chunk a few of its rollouts (with action noise, so that they differ)
are labelled, until the missing kind is complete or the step budget is spent. The traces'
provenance says so (``policy: td3_history``, the agent's steps, the noise).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["learner_traces", "CHUNK_STEPS", "ROLLOUTS_PER_CHUNK"]

CHUNK_STEPS = 5_000
ROLLOUTS_PER_CHUNK = 4
NOISE = (0.0, 0.1, 0.3, 0.5)


def learner_traces(
    case: Any,
    need_safe: int,
    need_unsafe: int,
    config: Any,
    seed: int,
    max_steps: int,
    log: Callable[[str], None] = print,
) -> tuple[Any, int]:
    """Up to ``need_safe`` safe and ``need_unsafe`` unsafe labelled traces of a plain TD3 agent
    trained for at most ``max_steps`` env steps, labelled by the oracle as the initial data
    are (None when none was found); returns them and the steps trained."""
    from cospec.envs.oracle import oracle_labels
    from cospec.rl import train
    from cospec.traces import TraceSet

    cfg = config.replace(total_steps=max_steps)
    agent = None
    kept: dict[bool, list[Any]] = {True: [], False: []}
    want = {True: need_safe, False: need_unsafe}
    chunk = 0
    while any(len(kept[k]) < want[k] for k in want) and (chunk + 1) * CHUNK_STEPS <= max_steps:
        chunk += 1
        agent = train(case, None, CHUNK_STEPS, None if agent else cfg, agent=agent, seed=seed,
                      progress=False)  # fmt: skip
        parts = [
            agent.evaluate(
                1, seed=seed * 1_000 + 10 * chunk + i, action_noise=NOISE[i % 4]
            ).traces.select([0])
            for i in range(ROLLOUTS_PER_CHUNK)
        ]
        batch = TraceSet.concat(parts)
        labels = np.asarray(oracle_labels(case, batch), dtype=bool)
        for i, safe in enumerate(labels):
            if len(kept[bool(safe)]) < want[bool(safe)]:
                prov = {"source": "initial", "iteration": None, "labeler": "oracle",
                        "policy": "td3_history", "agent_steps": agent.total_steps,
                        "action_noise": NOISE[i % 4], "seed": seed}  # fmt: skip
                kept[bool(safe)].append((batch.select([i]), prov))
        log(
            f"initial data from a TD3 learner: {agent.total_steps:,} steps, "
            f"{len(kept[True])}/{need_safe} safe, {len(kept[False])}/{need_unsafe} unsafe"
        )
    items = kept[True] + kept[False]
    if not items:
        return None, chunk * CHUNK_STEPS
    out = TraceSet(
        case.signals,
        [ts.traces[0, : ts.lengths[0]] for ts, _ in items],
        labels=[1] * len(kept[True]) + [0] * len(kept[False]),
        provenance=[p for _, p in items],
    )
    return out, chunk * CHUNK_STEPS
