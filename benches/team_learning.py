"""Learning as a team (docs/team.md): PPO with parameters shared across a team's vehicles,
trained in air with `vehicles = N` (recipe M1 of docs/ppo.md), three training seeds, each run's
final policy (no snapshot selection), scored on the test trials of `huauv eval --vehicles`
(seed 0, paired by trial) against the greedy Bug2 team of the same size in the same scene.

    python benches/team_learning.py --evals EVALS --baseline docs/data/team/greedy_bug2_trials.csv \
        docs/data/team/learning/test/greedy_bug2_env1_teammates_trials.csv --names n=T1 m=T2 \
        --out docs/data/team/learning/test

`--evals` holds one folder per run and mode, `<recipe><N>_s<seed>_<plain|greedy>/team_trials.csv`
(`huauv eval --policy [greedy:]ppo:RUN --vehicles SIZES --trials 50 --scenes env1 --domains air,water`).
Writes `ratios.csv` (one row per recipe, training size, seed, mode, evaluated size and cell)
and `table.md` (median [range] over the seeds of the ratio of the team's mean sigma to greedy
Bug2's, and the median count of trials with a collision).
"""

from __future__ import annotations

import argparse
import csv
import re
import statistics
from pathlib import Path


def trials(path: Path) -> dict:
    """(scene, domain, vehicles) -> {trial: (mean_sigma, collided)}."""
    out: dict = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["scene"], row["domain"], int(row["vehicles"]))
            out.setdefault(key, {})[int(row["trial"])] = (float(row["mean_sigma"]), int(row["collisions"]) > 0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--evals", type=Path, required=True)
    ap.add_argument("--baseline", type=Path, nargs="+", required=True,
                    help="greedy Bug2's team_trials.csv, one per scene file the runs used")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--names", nargs="*", default=[], help="PREFIX=NAME: a recipe's name in the table")
    args = ap.parse_args()
    names = dict(n.split("=", 1) for n in args.names)
    base: dict = {}
    for path in args.baseline:
        base.update(trials(path))
    rows = []
    for folder in sorted(args.evals.iterdir()):
        m = re.fullmatch(r"([a-z]+)(\d+)_s(\d+)_(plain|greedy)", folder.name)
        if not m or not (folder / "team_trials.csv").exists():
            continue
        recipe, trained, seed, mode = m.group(1), int(m.group(2)), int(m.group(3)), m.group(4)
        recipe = names.get(recipe, recipe)
        for key, mine in trials(folder / "team_trials.csv").items():
            ref = base.get(key)
            if not ref:
                continue
            paired = sorted(set(mine) & set(ref))
            ratio = sum(mine[t][0] for t in paired) / sum(ref[t][0] for t in paired)
            rows.append({
                "recipe": recipe, "trained_vehicles": trained, "seed": seed, "mode": mode,
                "scene": key[0], "domain": key[1], "vehicles": key[2], "trials": len(paired),
                "ratio_to_greedy_bug2": round(ratio, 4),
                "trials_with_collision": sum(mine[t][1] for t in paired),
            })
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "ratios.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["recipe"], r["trained_vehicles"], r["mode"], r["vehicles"], r["scene"], r["domain"]), []).append(r)
    lines = [
        "| recipe | trained with | policy | vehicles | cell | ratio to greedy Bug2, median [range] over the seeds | trials with a collision (median over the seeds) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (recipe, trained, mode, n, scene, domain), rs in sorted(groups.items()):
        ratios = [r["ratio_to_greedy_bug2"] for r in rs]
        hits = [r["trials_with_collision"] for r in rs]
        lines.append(
            f"| {recipe} | {trained} | {'greedy:' if mode == 'greedy' else ''}ppo | {n} | {scene} {domain} | "
            f"{statistics.median(ratios):.2f} [{min(ratios):.2f}, {max(ratios):.2f}] ({len(rs)} seeds) | {statistics.median(hits):.0f} of {rs[0]['trials']} |"
        )
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
