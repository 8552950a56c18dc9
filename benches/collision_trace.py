"""Where a policy's collisions start: each colliding trial of an evaluation replayed step by step,
with how long the vehicle had been inside a clearance zone (the nearest range reading under
`footprint + margin`) before the contact, and whether it had been in that zone and left it
before.

    python benches/collision_trace.py --policy ppo:RUN/snapshots/000009994240 \\
        --trials EVAL/trials.csv --scene env2 --domain air --margin-m 0.15 --out OUT

The trials come from `huauv eval`'s `trials.csv` (or a recipe's `seed_N/test/trials.csv`): every
trial of the cell that collided is run again with its seed in the Python env (bit for bit the
evaluation's episode; a replay whose end differs is reported, not hidden). The zone is read from
the observation's own range sectors, so it is what the policy could see: in air the LiDAR sees
all round and the nearest sector is the distance from the vehicle's centre to the nearest
surface; under water only the sonar's fan is seen. With `--margin-m` the training run's
`near_miss_m`, a trial that enters the zone is in states no training episode went on from (they
end there).

Writes `OUT/collisions.csv` (one row per collision), `OUT/last_steps.csv` (the last
`--last-steps` steps before each contact: pose, speeds, action, the three nearest sectors) and
`OUT/summary.md`.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
from pathlib import Path

import numpy as np

import huauv
import huauv.env


def write_csv_atomically(path: Path, header: list[str], rows: list[list[object]]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    os.replace(tmp, path)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a policy name huauv.policy takes (ppo:PATH, dsac:PATH, bug2, ...)")
    p.add_argument("--trials", type=Path, required=True, help="an evaluation's trials.csv")
    p.add_argument("--scene", default="env2")
    p.add_argument("--domain", default="air")
    p.add_argument("--margin-m", type=float, default=0.15, help="the zone's margin beyond the footprint (m)")
    p.add_argument("--footprint-m", type=float, default=0.354,
                   help="the footprint circle's radius (m; the shipped vehicle's 0.5 m x 0.5 m hull: 0.354)")
    p.add_argument("--last-steps", type=int, default=30)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()

    with open(args.trials, newline="") as f:
        rows = list(csv.DictReader(f))
    for field in ("scene", "domain", "seed", "steps", "collided", "trial"):
        if rows and field not in rows[0]:
            sys.exit(f"{args.trials}: no `{field}` column; is it an evaluation's trials.csv?")
    collided = [r for r in rows if r["scene"] == args.scene and r["domain"] == args.domain and r["collided"] == "1"]
    if not collided:
        print(f"{args.trials}: no trial of {args.scene} / {args.domain} collided")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    env = huauv.env.MonitoringEnv(scene=args.scene, domain=args.domain)
    policy = huauv.policy(args.policy, args.scene)
    zone_m = args.footprint_m + args.margin_m
    sectors = slice(env.observation_space.shape[0] - 24, env.observation_space.shape[0])
    max_range_m = 10.0

    collision_rows, last_rows = [], []
    for trial in collided:
        seed = int(trial["seed"])
        obs, _ = env.reset(seed=seed)
        policy.reset(seed)
        steps, info = [], {}
        for t in range(int(trial["steps"]) + 1):
            action = policy(obs)
            nearest = np.argsort(obs[sectors])[:3]
            steps.append((t, obs.copy(), np.asarray(action).copy(), nearest))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        replayed = len(steps) == int(trial["steps"]) and bool(info.get("collided"))
        nearest_m = np.array([s[1][sectors].min() * max_range_m for s in steps])
        inside = nearest_m < zone_m
        k = len(inside)
        j = k
        while j > 0 and inside[j - 1]:
            j -= 1
        entries = int(inside[0]) + int(np.sum(inside[1:] & ~inside[:-1]))
        collision_rows.append([
            trial["trial"], seed, len(steps), int(replayed), info.get("collision", ""), k - j,
            int(inside.sum()), entries, int(entries > 1), f"{nearest_m[-1]:.3f}",
        ])
        for t, o, a, near in steps[-args.last_steps:]:
            last_rows.append([
                trial["trial"], t, f"{o[0] * 5:.3f}", f"{o[1] * 5:.3f}", f"{np.degrees(np.arctan2(o[3], o[2])):.1f}",
                f"{o[4]:.3f}", f"{o[5]:.3f}", f"{a[0]:.3f}", f"{a[1]:.3f}",
                *[f"{n}:{o[sectors][n] * max_range_m:.3f}" for n in near],
            ])
        print(f"trial {trial['trial']}: contact at step {len(steps)} ({info.get('collision', '?')}), "
              f"{k - j} steps inside the {zone_m:.3f} m zone before it, {entries} entries in the trial")

    write_csv_atomically(args.out / "collisions.csv", [
        "trial", "seed", "steps", "replayed", "collision", "steps_inside_before_contact",
        "steps_inside_in_trial", "zone_entries", "left_the_zone_before", "nearest_at_contact_m",
    ], collision_rows)
    write_csv_atomically(args.out / "last_steps.csv", [
        "trial", "step", "x_m", "y_m", "yaw_deg", "speed_of_max", "yaw_rate_of_max", "action_v", "action_w",
        "nearest_sector_1", "nearest_sector_2", "nearest_sector_3",
    ], last_rows)
    before = [r[5] for r in collision_rows]
    once = sum(1 for r in collision_rows if r[8] == 0)
    mismatched = sum(1 for r in collision_rows if r[3] == 0)
    summary = (
        f"# Collisions of `{args.policy}` in {args.scene} / {args.domain}\n\n"
        f"{len(collision_rows)} colliding trials of `{args.trials}`; zone: nearest range under "
        f"{args.footprint_m} + {args.margin_m} = {zone_m:.3f} m.\n\n"
        f"- steps inside the zone before the contact: median {statistics.median(before)}, "
        f"range [{min(before)}, {max(before)}]\n"
        f"- trials whose only entry into the zone ended in the contact: {once} of {len(collision_rows)}\n"
        f"- replays whose end differs from the evaluation's: {mismatched}\n"
    )
    tmp = args.out / "summary.md.tmp"
    tmp.write_text(summary)
    os.replace(tmp, args.out / "summary.md")
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
