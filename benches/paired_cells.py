"""Per cell, a policy's ratio to Bug2 against a reference's on the same paired trials, with the
paired bootstrap 95 % interval of the difference (the trials resampled per cell, the same
indices for all three, as they ran the same seeds). An interval wholly below zero: the policy
is ahead of the reference in that cell beyond the trials' noise.

    python benches/paired_cells.py BUG2_DIR REFERENCE_DIR POLICY_DIR [POLICY_DIR ...]

Each DIR holds a `huauv eval` (or `huauv.evaluate`) run's trials.csv.
"""
from __future__ import annotations

import numpy as np

from ship_rule import paired_arguments, paired_sigmas, trial_sigmas


def main() -> None:
    args = paired_arguments(__doc__, "reference", "policies")
    bug2 = trial_sigmas(args.bug2)
    reference = paired_sigmas(args.reference, bug2, args.bug2)
    for folder in args.policies:
        policy = paired_sigmas(folder, bug2, args.bug2)
        rng = np.random.default_rng(args.seed)  # the same resamples for every policy
        print(folder)
        for cell in sorted(bug2):
            n = len(bug2[cell])
            idx = rng.integers(0, n, (args.resamples, n))
            base = bug2[cell][idx].mean(1)
            diff = policy[cell][idx].mean(1) / base - reference[cell][idx].mean(1) / base
            lo, hi = np.percentile(diff, [2.5, 97.5])
            ours, theirs = policy[cell].mean() / bug2[cell].mean(), reference[cell].mean() / bug2[cell].mean()
            verdict = "ahead" if hi < 0 else "behind" if lo > 0 else "level"
            print(f"  {cell[0]} {cell[1]}: {ours:.3f} against {theirs:.3f}, "
                  f"difference 95 % [{lo:+.3f}, {hi:+.3f}]: {verdict}")


if __name__ == "__main__":
    main()
