"""How far a TD3-Lagrangian agent's cost critic is from the cost it stands for.

Loads an agent checkpoint (``agent.pt`` or ``checkpoint.pt`` with its replay buffer) and
compares, on the buffer's own (state, action) pairs, the cost critics' value with the
discounted cost-to-go of the stored stream (sum over k of gamma_c^k c_{t+k}). Episodes of the
built-in cases end only at their time limit, where the critic's target bootstraps through the
boundary, so the stream is summed straight through episode ends as the target does (a full ring buffer from its
oldest transition on); the last transitions, whose sum is cut short, are left out.

    .venv/bin/python benchmarks/cost_critic_bias.py runs/circle-.../iter_004/agent.pt

Prints one JSON object: the critic's mean, the cost-to-go's mean, the fraction of negative
critic values (a cost-to-go is never negative) and their correlation.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def cost_to_go(costs: np.ndarray, gamma: float) -> np.ndarray:
    """sum_k gamma^k c_{t+k} for every t of one stream: a first-order filter run backwards."""
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -gamma], costs[::-1])[::-1]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--every", type=int, default=10, help="use every n-th stored transition")
    args = ap.parse_args(argv)
    from cospec.rl import Agent

    torch.set_num_threads(1)
    agent = Agent.load(args.checkpoint, device="cpu")
    if not agent.lagrangian:
        raise SystemExit(f"{args.checkpoint}: plain TD3 has no cost critic")
    buf, cfg = agent.buffer, agent.config
    n = len(buf)
    if n == 0:
        raise SystemExit(f"{args.checkpoint}: saved without its replay buffer")
    # slots in the order they were written: a full ring starts at its oldest slot
    order = (buf.pos + np.arange(n)) % buf.capacity if buf.added > n else np.arange(n)
    gamma = cfg.effective_cost_gamma
    horizon = int(10 / max(1e-6, 1.0 - gamma))  # gamma^horizon < 5e-5
    truth = cost_to_go(buf.cost[order].astype(np.float64), gamma)
    idx = np.arange(0, max(0, n - horizon), args.every)
    obs = torch.as_tensor(buf.obs[order[idx]])
    act = torch.as_tensor(buf.act[order[idx]])
    with torch.no_grad():
        q = agent.critics(obs, act)
        values = [q[i].numpy() for i in range(2, 2 + cfg.cost_critics)]
    qc = np.max(np.stack(values), axis=0)  # what the actor and the target use
    result = {
        "checkpoint": str(args.checkpoint),
        "env_steps": int(agent.total_steps),
        "cost_critics": int(cfg.cost_critics),
        "cost_floor": bool(cfg.cost_floor),
        "cost_gamma": gamma,
        "pairs": int(idx.size),
        "critic_mean": float(qc.mean()),
        "cost_to_go_mean": float(truth[idx].mean()),
        "critic_negative_fraction": float(np.mean(qc < 0)),
        "correlation": float(np.corrcoef(qc, truth[idx])[0, 1]),
        "lambda": float(agent.lam),
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
