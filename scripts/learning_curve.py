"""Learning curve: the seeder's success on one common test split against the size of its train set.

Each ``--point`` is a dataset (its train split's problem count is the x value), a results folder of
``seeder-bench run`` (depth and mesh runs of the model trained on that dataset, all on the same test
problems) and optionally the JSON that ``scripts/seed_quality.py`` printed for that model. Prints a
markdown table (success with its 95 % interval), fits ``success = a + b · log10(train problems)`` per
observation by least squares and writes a plot (success vs train problems, log x) with the fit drawn
on to 15 M problems, dashed beyond the measured points: a trend through a few points, not a prediction
the data supports.

Run: .venv/bin/python scripts/learning_curve.py --point data/ds480.zarr results/lc/480 quality480.json \\
         --point ... --out docs/learning_curve.png
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

EXTRAPOLATE = (50_000, 500_000, 15_000_000)  # train problems: 50 k, 500 k and the paper's 15 M


def fit_log_linear(n: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares ``y = a + b · log10(n)``: ``n (P,)`` problems, ``y (P,)`` [%] -> ``(a, b)``."""
    b, a = np.polyfit(np.log10(n), y, 1)
    return float(a), float(b)


def half_width(success: float, n: int) -> float:
    """Half-width [%] of the normal 95 % interval of a success rate ``success`` [%] over ``n`` problems."""
    p = success / 100.0
    return 100.0 * 1.96 * np.sqrt(p * (1.0 - p) / n)


def point(dataset: str, results: str, quality: str | None = None) -> dict:
    from benchmark.columns import load_columns, summary
    from datagen.store.dataset import open_dataset

    ds = open_dataset(dataset)
    out = {"dataset": dataset, "train_problems": int(len(ds.problems_in_split("train")))}
    for c in load_columns(results.split(",")):
        s = summary(c.runs)
        out[c.setup["observation"]] = {"problems": s["problems"], "success": s["success"],
                                       "time_median_s": s["time_median"], "time_p98_s": s["time_p98"]}
    if quality:
        with open(quality) as fh:
            q = json.load(fh)["all"]
        out["seed_best_rad"], out["seed_mean_rad"] = q["diffusion_best_rad"], q["diffusion_mean_rad"]
        out["straight_line_rad"] = q["straight_line_rad"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--point", nargs="+", action="append", required=True, metavar="PATH",
                    help="DATASET RESULTS_DIR[,RESULTS_DIR...] [SEED_QUALITY_JSON]")
    ap.add_argument("--out", default="docs/learning_curve.png", help="plot file")
    args = ap.parse_args()
    try:
        pts = [point(*p[:3]) if 2 <= len(p) <= 3 else None for p in args.point]
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if any(p is None for p in pts):
        print("error: each --point is DATASET RESULTS_DIR [SEED_QUALITY_JSON]", file=sys.stderr)
        return 1
    pts.sort(key=lambda p: p["train_problems"])
    obs = [o for o in ("depth", "mesh") if all(o in p for p in pts)]
    head = "| train problems | " + " | ".join(f"{o} success % | {o} plan time median / p98 [ms]" for o in obs)
    has_q = all("seed_best_rad" in p for p in pts)
    print(head + (" | seed best / mean / straight line [rad] |" if has_q else " |"))
    print("|" + "---|" * (1 + 2 * len(obs) + has_q))
    for p in pts:
        cells = [f"{p['train_problems']}"]
        for o in obs:
            r = p[o]
            cells += [f"{r['success']:.1f} ± {half_width(r['success'], r['problems']):.1f} (n={r['problems']})",
                      f"{1000 * r['time_median_s']:.0f} / {1000 * r['time_p98_s']:.0f}"]
        if has_q:
            cells.append(f"{p['seed_best_rad']:.3f} / {p['seed_mean_rad']:.3f} / {p['straight_line_rad']:.3f}")
        print("| " + " | ".join(cells) + " |")
    n = np.array([p["train_problems"] for p in pts], float)
    fits = {}
    print("\nFit success = a + b·log10(train problems), and what it gives beyond the data (EXTRAPOLATION):")
    for o in obs:
        y = np.array([p[o]["success"] for p in pts])
        a, b = fits[o] = fit_log_linear(n, y)
        pred = ", ".join(f"{int(x):,}: {min(100.0, a + b * np.log10(x)):.1f} %" for x in EXTRAPOLATE)
        print(f"- {o}: a = {a:.1f}, b = {b:+.1f} % per decade; {pred} (capped at 100 %)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    xs_in = np.geomspace(n.min(), n.max(), 50)
    xs_out = np.geomspace(n.max(), EXTRAPOLATE[-1], 50)
    for o, colour in zip(obs, ("tab:blue", "tab:orange")):
        a, b = fits[o]
        y = [p[o]["success"] for p in pts]
        err = [half_width(p[o]["success"], p[o]["problems"]) for p in pts]
        ax.errorbar(n, y, yerr=err, fmt="o", capsize=3, color=colour, label=f"{o} (measured, 95 % interval)")
        ax.plot(xs_in, a + b * np.log10(xs_in), "-", color=colour, lw=1)
        ax.plot(xs_out, np.minimum(100, a + b * np.log10(xs_out)), "--", color=colour, lw=1,
                label=f"{o} fit, extrapolated")
    ax.set_xscale("log")
    ax.set_xlabel("train problems")
    ax.set_ylabel("diffusion-50 success % (common test split)")
    ax.set_ylim(0, 100)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"\nplot: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
