"""How the fit and its version space cope with wrong labels on circle (run by hand)

The paper's circle traces (``../shared/data/paper_initial_traces/circle.npz``: its first 10 +
10, "initial", and all 400, "all"), labelled by the true formula, then a share ``p`` of the
labels flipped: exactly ``round(p * n)`` of them, drawn uniformly without replacement from a
seeded generator (``--modes boundary``: drawn with the weights of a labeller who misjudges near
misses, ``cospec.labeling.teachers.boundary_flip_probabilities``). Each set is fitted as the
loop fits (BO + polish + version space, tie-break "centre", the case's budget) once with the
version-space tolerance 0 and once with "auto". Per setting it prints and writes: the largest
parameter error of the fit and of the version space's centre against the truth (x_neg -1.2,
x_pos 1.0), the largest width, whether the truth lies inside [lo, hi] of every parameter, and
how many suspects (labels every member contradicts) are flipped labels and how many are clean.

With ``--rules`` it measures the tolerance rules instead, exactly and in a second: a 1-parameter
threshold ``G(not(v > u))`` over ``n`` bumps of uniform height in [0, 2] (truth u = 1), labels
flipped with probability ``p`` each, the rate evaluated on a grid of 2001 values of u; per rule
(0, "auto", and "e + 1": as many more misclassified traces as the best fit contradicts, plus
one), how often the truth is a member and the median width.

    .venv/bin/python benchmarks/first_fit_noise.py [--data initial all] [--p 0 0.1 0.2]
        [--seeds 0 1 2] [--modes uniform] [--budget 100 --n-init 50] [--out rows.json]
    .venv/bin/python benchmarks/first_fit_noise.py --rules [--out rules.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from cospec.envs import get_case, oracle_labels
from cospec.fileio import write_json
from cospec.mining import VersionSpaceSettings, fit, parameter_error
from cospec.mining.objective import robustness_matrix
from cospec.traces import load_paper_traces

PAPER = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"
TOLERANCES = (0.0, "auto")


def flipped(rho: np.ndarray, p: float, mode: str, rng: np.random.Generator) -> np.ndarray:
    """Indices of the labels to flip: ``round(p * n)`` of them, without replacement."""
    n = len(rho)
    k = int(round(p * n))
    if k == 0:
        return np.zeros(0, dtype=int)
    if mode == "uniform":
        return np.sort(rng.choice(n, size=k, replace=False))
    from cospec.labeling.teachers import boundary_flip_probabilities

    w, _ = boundary_flip_probabilities(rho, p)
    return np.sort(rng.choice(n, size=k, replace=False, p=w / w.sum()))


def rule_study(ns=(20, 60, 200), ps=(0.0, 0.1, 0.2), seeds: int = 20) -> list[dict]:
    """Membership of the truth and width under each tolerance rule (the module text)."""
    from cospec import stl
    from cospec.mining import auto_tolerance
    from cospec.mining.objective import mcr_from_robustness
    from cospec.traces import TraceSet

    formula = stl.parse("G(not(v > u))", signals=["v"])
    grid = np.linspace(0.0, 2.0, 2001)[:, None]
    truth_at = 1000  # grid[1000] == 1.0
    rows = []
    for n in ns:
        for p in ps:
            got: dict[str, list] = {"0": [], "auto": [], "e+1": []}
            for seed in range(seeds):
                rng = np.random.default_rng([n, int(round(p * 1000)), seed])
                v = rng.uniform(0.0, 2.0, n)[:, None] * np.sin(np.linspace(0, np.pi, 31)) ** 2
                ts = TraceSet(("v",), v[..., None])
                truth = v.max(axis=1) < 1.0
                labels = np.where(rng.random(n) < p, ~truth, truth).astype(np.int8)
                rob = robustness_matrix(formula, ts, grid)
                rates = mcr_from_robustness(rob, labels)
                b = int(np.argmin(rates))
                tol, detail = auto_tolerance(rob[b], labels)
                e1 = (detail["wrong_labels"] + 1) * detail["miss_cost"]
                for rule, t in (("0", 0.0), ("auto", tol), ("e+1", e1)):
                    member = rates <= rates[b] + t + 1e-12
                    width = float(np.ptp(grid[member]))
                    got[rule].append((bool(member[truth_at]), width, t / detail["miss_cost"]))
            for rule, v in got.items():
                a = np.array(v, dtype=float)
                rows.append({"n": n, "p": p, "rule": rule, "seeds": seeds,
                             "truth_member": float(a[:, 0].mean()),
                             "median_width": float(np.median(a[:, 1])),
                             "mean_extra_misses": float(a[:, 2].mean())})  # fmt: skip
            print(f"   n={n:3d} p={p:.2f}: " + "  ".join(
                f"{r['rule']:4s} truth a member {r['truth_member']:.2f}, width "
                f"{r['median_width']:.3f} ({r['mean_extra_misses']:.1f} misses)"
                for r in rows[-3:]), flush=True)  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", default=["initial", "all"], choices=["initial", "all"])
    ap.add_argument("--p", nargs="+", type=float, default=[0.0, 0.1, 0.2])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--modes", nargs="+", default=["uniform"], choices=["uniform", "boundary"])
    ap.add_argument("--budget", type=int, default=None, help="default: the case's (100)")
    ap.add_argument("--n-init", type=int, default=None, help="default: the case's (50)")
    ap.add_argument("--out", default=None, help="write all rows as JSON here")
    ap.add_argument("--rules", action="store_true", help="the synthetic study of the rules only")
    args = ap.parse_args(argv)
    if args.rules:
        print("threshold G(not(v > u)), truth u = 1, 20 seeds per line, exact grid")
        rows = rule_study()
        if args.out:
            print(f"wrote {write_json(args.out, rows)}")
        return 0
    case = get_case("circle")
    true = dict(case.true_params)
    names = list(true)
    budget = args.budget or case.fit_budget
    n_init = args.n_init or min(case.fit_n_init, budget)
    full = load_paper_traces(PAPER / "circle.npz")
    full = full.with_labels(oracle_labels(case, full), labeler="oracle")
    rho_full = robustness_matrix(case.template_formula(), full, true)
    initial = np.array([p["paper_index"] < 10 for p in full.provenance])
    sets = {"initial": initial, "all": np.ones(len(full), dtype=bool)}
    rows = []
    t_all = time.perf_counter()
    print(f"circle: true {true}, budget {budget} ({n_init} initial), BO + polish, centre")
    for data_name in args.data:
        base, rho = full.select(sets[data_name]), rho_full[sets[data_name]]
        print(f"\n== {data_name}: {len(base)} traces ({base.n_safe} safe, {base.n_unsafe} unsafe)")
        for mode in args.modes:
            for p in args.p:
                for seed in args.seeds:
                    rng = np.random.default_rng([seed, int(round(p * 1000)), 17])
                    flips = flipped(rho, p, mode, rng)
                    labels = base.labels.copy()
                    labels[flips] = 1 - labels[flips]
                    ts = base.with_labels(labels, labeler=f"oracle, {len(flips)} flipped")
                    for tol in TOLERANCES:
                        t0 = time.perf_counter()
                        res = fit(case.template, ts, case.bounds, method="bo", budget=budget,
                                  n_init=n_init, seed=seed, polish=True, tiebreak="centre",
                                  version_space=VersionSpaceSettings(tolerance=tol))  # fmt: skip
                        vs = res.space
                        sus = {s["index"] for s in res.suspects}
                        row = {
                            "data": data_name, "mode": mode, "p": p, "seed": seed,
                            "tolerance_setting": tol, "tolerance": vs.tolerance,
                            "extra_misses": vs.tolerance_detail.get("extra_misses"),
                            "wrong_labels": vs.tolerance_detail.get("wrong_labels"),
                            "n": len(ts), "flipped": len(flips), "mcr": res.mcr,
                            "params": res.params,
                            "max_error": parameter_error(None, res.params, true)["max_abs"],
                            "centre_error": parameter_error(None, vs.centre, true)["max_abs"],
                            "width": vs.width, "max_width": vs.max_width,
                            "lo": vs.lo, "hi": vs.hi,
                            "truth_inside": all(vs.lo[k] <= true[k] <= vs.hi[k] for k in names),
                            "suspects": len(sus),
                            "flipped_suspects": len(sus & set(flips.tolist())),
                            "clean_suspects": len(sus - set(flips.tolist())),
                            "seconds": time.perf_counter() - t0,
                        }  # fmt: skip
                        rows.append(row)
                        print(f"   {mode:8s} p={p:.2f} seed {seed} tol {str(tol):4s} "
                              f"({row['tolerance']:.4f}): error {row['max_error']:.3f} "
                              f"(centre {row['centre_error']:.3f}), width {vs.max_width:.3f}, "
                              f"truth inside {'yes' if row['truth_inside'] else 'NO '}, "
                              f"suspects {row['flipped_suspects']}/{len(flips)} flipped + "
                              f"{row['clean_suspects']} clean  [{row['seconds']:.1f} s]",
                              flush=True)  # fmt: skip
    print("\n== per setting, over seeds: mean max error (fit / centre), mean max width, truth "
          "inside, flipped among suspects, clean suspects")  # fmt: skip
    keys = sorted({(r["data"], r["mode"], r["p"], str(r["tolerance_setting"])) for r in rows},
                  key=lambda k: (args.data.index(k[0]), k[1], k[2], k[3]))  # fmt: skip
    summary = []
    for key in keys:
        g = [r for r in rows if (r["data"], r["mode"], r["p"], str(r["tolerance_setting"])) == key]
        s = {
            "data": key[0], "mode": key[1], "p": key[2], "tolerance_setting": key[3],
            "runs": len(g),
            "max_error": float(np.mean([r["max_error"] for r in g])),
            "centre_error": float(np.mean([r["centre_error"] for r in g])),
            "max_width": float(np.mean([r["max_width"] for r in g])),
            "truth_inside": sum(r["truth_inside"] for r in g),
            "flipped": sum(r["flipped"] for r in g),
            "flipped_suspects": sum(r["flipped_suspects"] for r in g),
            "clean_suspects": sum(r["clean_suspects"] for r in g),
        }  # fmt: skip
        summary.append(s)
        print(f"   {key[0]:7s} {key[1]:8s} p={key[2]:.2f} tol {key[3]:4s}: error "
              f"{s['max_error']:.3f} / {s['centre_error']:.3f}, width {s['max_width']:.3f}, "
              f"inside {s['truth_inside']}/{s['runs']}, suspects {s['flipped_suspects']}/"
              f"{s['flipped']} flipped + {s['clean_suspects']} clean")  # fmt: skip
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s on {os.cpu_count()} cores")
    if args.out:
        print(f"wrote {write_json(args.out, {'rows': rows, 'summary': summary})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
