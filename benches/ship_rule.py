"""The rule for replacing the shipped policy (docs/experiments.md, "A residual policy on top of
pursuit"): a candidate replaces it when the paired bootstrap 95 % interval of its four-cell
validation score against the shipped policy's lies below zero. The score is the mean over the
four cells of the policy's mean sigma over Bug2's on the same trials; the trials are resampled
per cell, the same indices for all three policies (they ran the same seeds).

    huauv eval --policy bug2 --trials 20 --seed 1000000 --out runs/val/bug2
    huauv eval --policy guarded:dsac --trials 20 --seed 1000000 --out runs/val/shipped
    huauv eval --policy guarded:dsac:CANDIDATE --trials 20 --seed 1000000 --out runs/val/candidate
    python benches/ship_rule.py runs/val/bug2 runs/val/shipped runs/val/candidate [...]

Prints, for each candidate, its score, the shipped policy's, and the interval of the difference.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def trial_sigmas(folder: Path) -> dict[tuple[str, str], np.ndarray]:
    """Per cell, each trial's mean sigma over the targets, in trial order."""
    cells: dict[tuple[str, str], list[tuple[int, float, int]]] = {}
    with open(folder / "trials.csv", newline="") as f:
        for row in csv.DictReader(f):
            keys = sorted(k for k in row if k.startswith("mean_sigma_"))
            sigma = float(np.mean([float(row[k]) for k in keys]))
            cells.setdefault((row["scene"], row["domain"]), []).append(
                (int(row["trial"]), sigma, int(row["seed"])))
    return {c: np.array([s for _, s, _ in sorted(rows)]) for c, rows in cells.items()}


def scores(bug2: dict, policy: dict, index: dict) -> float:
    return float(np.mean([policy[c][index[c]].mean() / bug2[c][index[c]].mean() for c in bug2]))


def paired_arguments(doc: str, reference: str, policies: str) -> argparse.Namespace:
    """The command line of a paired comparison: Bug2's trials, the reference's, the policies'."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bug2", type=Path)
    p.add_argument(reference, type=Path)
    p.add_argument(policies, type=Path, nargs="+")
    p.add_argument("--resamples", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


def paired_sigmas(folder: Path, bug2: dict, bug2_folder: Path) -> dict[tuple[str, str], np.ndarray]:
    """`trial_sigmas` of a policy that ran the same cells and trials as Bug2 (or an exit)."""
    mine = trial_sigmas(folder)
    if set(mine) != set(bug2) or any(len(mine[c]) != len(bug2[c]) for c in bug2):
        raise SystemExit(f"{folder}: not the same cells and trials as {bug2_folder}")
    return mine


def main() -> None:
    args = paired_arguments(__doc__, "shipped", "candidates")
    bug2, shipped = trial_sigmas(args.bug2), trial_sigmas(args.shipped)
    for candidate in args.candidates:
        mine = paired_sigmas(candidate, bug2, args.bug2)
        rng = np.random.default_rng(args.seed)
        whole = {c: np.arange(len(bug2[c])) for c in bug2}
        diffs = []
        for _ in range(args.resamples):
            index = {c: rng.integers(0, len(bug2[c]), len(bug2[c])) for c in bug2}
            diffs.append(scores(bug2, mine, index) - scores(bug2, shipped, index))
        low, high = np.percentile(diffs, [2.5, 97.5])
        verdict = "replaces the shipped policy" if high < 0 else "does not replace it"
        print(f"{candidate}: score {scores(bug2, mine, whole):.3f}, shipped {scores(bug2, shipped, whole):.3f}, "
              f"difference 95 % [{low:+.3f}, {high:+.3f}]: {verdict}")


if __name__ == "__main__":
    main()
