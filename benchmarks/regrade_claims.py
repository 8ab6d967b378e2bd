"""Claim-level figures of a ``deepc-casadi compare`` output folder (docs/results.md).

Reads ``runs.csv`` and ``results.csv`` and prints, per tuner, over the (data set, seed)
pairs:

* the noise-change claim (§4.2.2): the share of windows lying entirely after the change whose
  J exceeds the maximum J of the windows before it, and the runs where most of them do
  (">50 %": the paper's "surge"), with a Clopper-Pearson interval;
* when the run leaves the origin: the first step with max |y| > 0.5 (before / after the
  change / never);
* the paired comparison with the baseline: pairs where the tuner is lower, by J after the
  change, by the stage cost and by the tail RMS.

Run::

    PYTHONPATH=. python benchmarks/regrade_claims.py runs/full_gaussian [--change 600]
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from deepc_casadi.experiments.statistics import rate_interval


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="a compare output folder")
    ap.add_argument("--change", type=int, default=600, help="first changed step (600)")
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--drift", type=float, default=0.5, help="|y| that counts as left (0.5)")
    ap.add_argument("--baseline", default="fixed")
    args = ap.parse_args()
    out = Path(args.out)
    series: dict[tuple, dict] = defaultdict(lambda: {"J": [], "y": []})
    with open(out / "results.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            key = (r["tuner"], r["data_seed"], r["seed"])
            series[key]["J"].append(float(r["J"]))
            ys = [float(v) for k, v in r.items() if k.startswith("y")]
            series[key]["y"].append(max(abs(v) for v in ys))
    ch, w = args.change, args.window
    by_tuner: dict[str, list] = defaultdict(list)
    for (tu, ds, seed), s in sorted(series.items()):
        J, y = np.array(s["J"]), np.array(s["y"])
        before, after = J[w - 1 : ch], J[ch + w - 1 :]
        frac = float(np.mean(after > np.nanmax(before))) if after.size else float("nan")
        left = np.flatnonzero(y > args.drift)
        when = "never" if left.size == 0 else ("before" if left[0] < ch else "after")
        by_tuner[tu].append((ds, seed, frac, when, int(left[0]) if left.size else -1))
    print(
        "| tuner | runs | surge (> 50 % of later windows above the earlier max) | "
        "share of later windows above, median [range] | left the origin before / after "
        "the change / never |"
    )
    print("|---|---|---|---|---|")
    for tu, rr in by_tuner.items():
        fr = np.array([r[2] for r in rr])
        k = int(np.sum(fr > 0.5))
        ci = rate_interval(k, len(rr))
        when = [r[3] for r in rr]
        print(
            f"| {tu} | {len(rr)} | {k}/{len(rr)} [{ci.low:.2f}, {ci.high:.2f}] | "
            f"{100 * np.median(fr):.0f} % [{100 * fr.min():.0f}, {100 * fr.max():.0f}] | "
            f"{when.count('before')} / {when.count('after')} / {when.count('never')} |"
        )
    runs = _rows(out / "runs.csv")
    base = {(r["data_seed"], r["seed"]): r for r in runs if r["tuner"] == args.baseline}
    print()
    print(f"| tuner | lower than {args.baseline}: J after | stage cost | tail RMS |")
    print("|---|---|---|---|")
    tuners = list(dict.fromkeys(r["tuner"] for r in runs))
    for tu in tuners:
        if tu == args.baseline:
            continue
        rr = [r for r in runs if r["tuner"] == tu]
        cells = []
        for key in ("J_after", "stage_cost", "tail_rms"):
            wins = sum(float(r[key]) < float(base[(r["data_seed"], r["seed"])][key]) for r in rr)
            cells.append(f"{wins}/{len(rr)}")
        print(f"| {tu} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
