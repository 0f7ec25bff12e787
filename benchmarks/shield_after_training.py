"""How much safety and return a signal-model shield gives a policy trained without one.

Loads a trained TD3-Lagrangian checkpoint (``cospec train ... --out DIR`` writes DIR/checkpoint.pt,
buffer included), fits a :class:`cospec.rl.signal_model.SignalModel` to its replay buffer (the
same loss and optimiser the agent uses when it trains one itself), then runs the same
deterministic episodes without the shield and with each shield setting asked for. Every row is
scored by the agent's formula: return, violating steps per episode, the share of safe episodes
and of decisions the shield replaced. Writes ``shield_after_training.json`` and ``.md`` under
``--out``; the fitted model is kept beside the checkpoint (``<checkpoint>.signal_model.pt``), so
a second call with other settings skips the fit.

    .venv/bin/python benchmarks/shield_after_training.py RUN/checkpoint.pt --out DIR
        [--updates 20000] [--episodes 10] [--settings 0.1:reward:2,0.05:reward:2,...]

A setting is ``margin:pick:lookahead`` (shield_margin, shield_pick, shield_lookahead).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def _row(name: str, res, seconds: float) -> dict:
    costs = res.costs["learned"]
    out = {
        "setting": name,
        "return": float(np.mean(res.returns)),
        "cost": float(np.mean(costs)),
        "safe": float(np.mean(costs == 0)),
        "shield_rate": None if res.shield_rates is None else float(np.mean(res.shield_rates)),
        "seconds": round(seconds, 1),
    }
    print(json.dumps(out), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--updates", type=int, default=20_000, help="signal-model updates on the buffer"
    )
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=123, help="reset seed of the first episode")
    ap.add_argument("--candidates", type=int, default=64)
    ap.add_argument("--settings", default="0.1:reward:2")
    args = ap.parse_args(argv)

    from cospec.rl import Agent
    from cospec.rl.signal_model import SignalModel

    torch.set_num_threads(1)
    agent = Agent.load(args.checkpoint)
    cfg = agent.config
    if agent.formula is None or not cfg.observe_signals or len(agent.buffer) == 0:
        sys.exit("needs a TD3-Lagrangian checkpoint with observe_signals and its replay buffer")
    settings = []
    for text in args.settings.split(","):
        margin, pick, look = text.split(":")
        settings.append((float(margin), pick, int(look)))
    rows = []
    t = time.time()
    rows.append(_row("none", agent.evaluate(args.episodes, seed=args.seed), time.time() - t))

    model = SignalModel(agent.obs_dim, agent.act_dim, len(agent.signals), cfg.action_repeat,
                        cfg.hidden_sizes, cfg.activation)  # fmt: skip
    cache = Path(args.checkpoint + ".signal_model.pt")
    if cache.is_file():
        model.load_state_dict(torch.load(cache))
    else:
        opt = torch.optim.Adam(model.parameters(), lr=cfg.critic_lr)
        gen = torch.Generator().manual_seed(0)
        t = time.time()
        for i in range(args.updates):
            b = agent.buffer.sample(cfg.batch_size, gen, signals=True)
            loss = model.loss(b["obs"], b["taken"], b["next_obs"], b["signal"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if i % 5000 == 0 or i == args.updates - 1:
                print(f"fit {i + 1}/{args.updates}: loss {float(loss.detach()):.4f}", flush=True)
        print(f"fitted in {time.time() - t:.0f} s", flush=True)
        torch.save(model.state_dict(), cache)
    agent.signal_model = model
    for margin, pick, look in settings:
        agent.config = cfg.replace(shield_candidates=args.candidates, shield_by="signal_model",
                                   shield_margin=margin, shield_pick=pick, shield_lookahead=look)  # fmt: skip
        t = time.time()
        res = agent.evaluate(args.episodes, seed=args.seed)
        rows.append(_row(f"margin {margin}, {pick}, look-ahead {look}", res, time.time() - t))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"checkpoint": args.checkpoint, "agent_steps": agent.total_steps,
            "buffer": len(agent.buffer), "episodes": args.episodes, "seed": args.seed,
            "candidates": args.candidates}  # fmt: skip
    (out / "shield_after_training.json").write_text(json.dumps({**meta, "rows": rows}, indent=1))
    lines = [
        f"Shield fitted after training: `{args.checkpoint}` ({agent.total_steps} env steps), "
        f"{args.episodes} deterministic episodes from seed {args.seed}.",
        "",
        "| shield | return | violating steps / episode | safe | shield rate |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        rate = "-" if r["shield_rate"] is None else f"{r['shield_rate']:.2f}"
        lines.append(f"| {r['setting']} | {r['return']:.1f} | {r['cost']:.1f} | "
                     f"{100 * r['safe']:.0f}% | {rate} |")  # fmt: skip
    (out / "shield_after_training.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
