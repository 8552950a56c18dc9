"""A recipe of a learner on the native vector env (PPO, or DSAC at scale with `--algo dsac`) on
the protocol of docs/experiments.md: train it with several seeds, score every snapshot on
validation seeds, select one per seed by a rule fixed here in advance, and report the selected
snapshots on test seeds no selection has seen.

    python benches/ppo_recipe.py --config recipe.toml --seeds 0 1 2 --env-steps 20000000 \\
        --out runs/ppo_recipe [--parallel 2]
    python benches/ppo_recipe.py --algo dsac --config dsac.toml --seeds 0 1 2 --parallel 3 \\
        --env-steps 4000000 --snapshot-every 61 --out runs/dsac_recipe
    python benches/ppo_recipe.py --config recipe.toml --train-scenes crossing3d \\
        --cells crossing3d:air crossing3d:water --out runs/ppo_crossing3d

- **Other scenes**: `--train-scenes` (default `env1,env2`) and `--cells` (default the four
  cells of Table I) train and score elsewhere, for example the 3-D crossing task; Bug2's
  test trials are then run here rather than read from docs/data/results/bug2.

- **Training**: `huauv train --algo ppo` (or `--algo dsac --envs 256`) in air, Env 1 and Env 2
  together (half the envs in each), `--snapshot-every` rollouts (PPO) or iterations of 16 vector
  steps (DSAC) a policy folder. With `--parallel 2` two seeds train at once, each on one
  vector-env thread (PPO: `threads = 1` is added to the recipe unless it sets its own; DSAC:
  `--vector-threads 1`). An interrupted PPO seed is resumed from its checkpoint; DSAC's vector
  path does not resume, so an interrupted DSAC seed's folder must be removed.
- **Validation**: each snapshot, bare, `--val-trials` (20) trials per cell on seeds from
  `--val-seed` (1,000,000), all four cells (water zero-shot, on sonar), paired with Bug2 on the
  same seeds. The score is the geometric mean of the four cells' mean-sigma ratios to Bug2 (a
  collision ends a trial and its targets' uncertainty grows unchecked to the horizon,
  docs/evaluation.md's horizon rule, so it counts in the ratio).
- **Selection**: per seed, the snapshot with the lowest score.
- **Test**: the selected snapshots, `--test-trials` (100) per cell on seeds from 0, against
  Bug2's trials in docs/data/results/bug2 (the README's Table I seeds).

Writes into `--out`: `curves.csv` (seed, env steps, the training loop's minutes, four ratios,
four collision counts, score), `selected.csv`, `report.md` (per seed, then the median and the
range over seeds) and `curves.png` when matplotlib is installed. Evaluations already on disk are
reused, so a rerun only does what is missing; `--no-train` scores the snapshots of runs
stopped early.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from ship_rule import paired_sigmas, trial_sigmas

REPO = Path(__file__).resolve().parents[1]
EXE = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release" / "huauv"
TABLE_CELLS = [("env1", "air"), ("env1", "water"), ("env2", "air"), ("env2", "water")]
# The cells scored (set from --cells in main).
CELLS = list(TABLE_CELLS)
TEST_BUG2 = REPO / "docs" / "data" / "results" / "bug2"


def collisions(folder: Path) -> dict:
    """Per cell, the trials that collided."""
    hits: dict = {}
    with open(folder / "trials.csv", newline="") as f:
        for row in csv.DictReader(f):
            cell = (row["scene"], row["domain"])
            hits[cell] = hits.get(cell, 0) + int(row["collided"])
    return hits


def ratios(policy: Path, bug2: Path) -> tuple[list[float], list[int]]:
    """The four cells' mean-sigma ratios to Bug2 on the paired trials, and their collisions."""
    base = trial_sigmas(bug2)
    mine = paired_sigmas(policy, base, bug2)
    hits = collisions(policy)
    return [float(mine[c].mean() / base[c].mean()) for c in CELLS], [hits.get(c, 0) for c in CELLS]


def score(cell_ratios: list[float]) -> float:
    return math.exp(statistics.fmean(math.log(r) for r in cell_ratios))


def evaluate(exe: Path, policy: str, trials: int, seed: int, out: Path) -> Path:
    if not (out / "trials.csv").exists():
        scenes = ",".join(dict.fromkeys(s for s, _ in CELLS))
        domains = ",".join(dict.fromkeys(d for _, d in CELLS))
        cmd = [str(exe), "eval", "--policy", policy, "--trials", str(trials), "--seed", str(seed),
               "--scenes", scenes, "--domains", domains, "--out", str(out), "--force"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def loop_minutes(run: Path) -> dict[int, float]:
    """Env steps -> the training loop's minutes so far (stepping, network calls, updates)."""
    total, out = 0.0, {}
    with open(run / "iterations.csv", newline="") as f:
        for row in csv.DictReader(f):
            total += float(row["env_s"]) + float(row["inference_s"]) + float(row["update_s"])
            out[int(row["env_steps"])] = total / 60
    return out


def train_command(exe: Path, args, config: Path, seed: int, run: Path) -> list[str]:
    if args.algo == "dsac":
        if run.exists():
            sys.exit(f"ppo_recipe: {run} holds an unfinished DSAC run, which cannot resume: remove it")
        threads = ["--vector-threads", "1"] if args.parallel > 1 else []
        return [str(exe), "train", "--algo", "dsac", "--envs", str(args.envs), "--scene", args.train_scenes,
                "--domain", "air", "--config", str(config), "--seed", str(seed), "--env-steps",
                str(args.env_steps), "--snapshot-every", str(args.snapshot_every), *threads, "--out", str(run)]
    if (run / "checkpoint").exists():
        # A run's snapshots are a setting of each invocation, not of the run: keep taking them.
        return [str(exe), "train", "--algo", "ppo", "--resume", str(run), "--env-steps", str(args.env_steps),
                "--snapshot-every", str(args.snapshot_every)]
    return [str(exe), "train", "--algo", "ppo", "--scene", args.train_scenes, "--domain", "air",
            "--config", str(config), "--seed", str(seed), "--env-steps", str(args.env_steps),
            "--snapshot-every", str(args.snapshot_every), "--out", str(run)]


def trained(run: Path, env_steps: int) -> bool:
    minutes = loop_minutes(run) if (run / "iterations.csv").exists() else {}
    return bool(minutes) and max(minutes) >= env_steps and (run / "checkpoint").exists()


def train_all(exe: Path, args, config: Path) -> dict[int, float]:
    """Trains the seeds not yet trained, `--parallel` at a time; the wall-clock minutes of each."""
    pending = [s for s in args.seeds if not trained(args.out / f"seed_{s}" / "run", args.env_steps)]
    running: list[tuple[int, subprocess.Popen, float]] = []
    wall: dict[int, float] = {}
    while pending or running:
        while pending and len(running) < args.parallel:
            seed = pending.pop(0)
            run = args.out / f"seed_{seed}" / "run"
            run.parent.mkdir(parents=True, exist_ok=True)
            log = open(run.parent / "train.log", "a")
            proc = subprocess.Popen(train_command(exe, args, config, seed, run), stdout=log, stderr=log)
            print(f"seed {seed}: training ({run})", flush=True)
            running.append((seed, proc, time.monotonic()))
        time.sleep(5)
        for item in list(running):
            seed, proc, start = item
            if proc.poll() is not None:
                running.remove(item)
                if proc.returncode != 0:
                    sys.exit(f"ppo_recipe: seed {seed}'s training failed; see {args.out}/seed_{seed}/train.log")
                wall[seed] = (time.monotonic() - start) / 60
                print(f"seed {seed}: trained in {wall[seed]:.1f} min", flush=True)
    return wall


def recipe_config(args) -> Path:
    import tomllib

    text = args.config.read_text()
    settings = tomllib.loads(text)
    if args.algo == "ppo" and args.parallel > 1 and "threads" not in settings:
        text += "\n# added by benches/ppo_recipe.py: seeds train side by side, one thread each\nthreads = 1\n"
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "recipe.toml"
    path.write_text(text)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=["ppo", "dsac"], default="ppo",
                   help="the learner: PPO, or DSAC at scale (`huauv train --algo dsac --envs N`)")
    p.add_argument("--envs", type=int, default=256, help="with --algo dsac: envs stepped together (PPO's are its config's)")
    p.add_argument("--config", type=Path, required=True, help="the recipe: a PpoConfig TOML (a DsacConfig with --algo dsac)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--env-steps", type=int, default=20_000_000)
    p.add_argument("--snapshot-every", type=int, default=100, help="rollouts between snapshots")
    p.add_argument("--parallel", type=int, default=1, help="seeds trained at once")
    p.add_argument("--val-trials", type=int, default=20)
    p.add_argument("--val-seed", type=int, default=1_000_000)
    p.add_argument("--test-trials", type=int, default=100)
    p.add_argument("--no-train", action="store_true",
                   help="score the snapshots already on disk (runs stopped early), training nothing")
    p.add_argument("--train-scenes", default="env1,env2", help="the scenes trained in (comma-separated)")
    p.add_argument("--cells", nargs="+", default=[f"{s}:{d}" for s, d in TABLE_CELLS],
                   help="the cells scored, as SCENE:DOMAIN (default: Table I's four)")
    p.add_argument("--exe", type=Path, default=EXE)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    CELLS[:] = [tuple(c.split(":", 1)) for c in args.cells]
    if any(len(c) != 2 for c in CELLS):
        sys.exit("ppo_recipe: --cells takes SCENE:DOMAIN pairs, for example env2:water")
    if not args.exe.exists():
        sys.exit(f"ppo_recipe: no binary at {args.exe} (build it, or give --exe)")
    config = recipe_config(args)
    wall = {} if args.no_train else train_all(args.exe, args, config)

    val_bug2 = evaluate(args.exe, "bug2", args.val_trials, args.val_seed, args.out / "val_bug2")
    test_bug2 = (TEST_BUG2 if CELLS == TABLE_CELLS
                 else evaluate(args.exe, "bug2", args.test_trials, 0, args.out / "test_bug2"))
    curves, selected = [], []
    for seed in args.seeds:
        run = args.out / f"seed_{seed}" / "run"
        minutes = loop_minutes(run)
        snapshots = sorted((run / "snapshots").iterdir()) if (run / "snapshots").exists() else []
        best = None
        for snap in snapshots:
            steps = int(snap.name)
            val = evaluate(args.exe, f"{args.algo}:{snap}", args.val_trials, args.val_seed,
                           args.out / f"seed_{seed}" / "val" / snap.name)
            r, hits = ratios(val, val_bug2)
            row = {"seed": seed, "env_steps": steps, "loop_minutes": round(minutes.get(steps, float("nan")), 2),
                   **{f"ratio_{s}_{d}": round(x, 4) for (s, d), x in zip(CELLS, r)},
                   **{f"collisions_{s}_{d}": h for (s, d), h in zip(CELLS, hits)},
                   "score": round(score(r), 4)}
            curves.append(row)
            print(f"seed {seed} {steps:>10} steps: {' '.join(f'{x:.2f}' for x in r)}  collisions {hits}  score {row['score']:.3f}", flush=True)
            if best is None or row["score"] < best[1]["score"]:
                best = (snap, row)
        if best is None:
            sys.exit(f"ppo_recipe: {run} has no snapshots (train with --snapshot-every)")
        snap, row = best
        test = evaluate(args.exe, f"{args.algo}:{snap}", args.test_trials, 0, args.out / f"seed_{seed}" / "test")
        r, hits = ratios(test, test_bug2)
        selected.append({"seed": seed, "snapshot": str(snap.relative_to(args.out)), "env_steps": row["env_steps"],
                         "loop_minutes": row["loop_minutes"], "train_wall_minutes": round(wall.get(seed, float("nan")), 1),
                         "val_score": row["score"],
                         **{f"test_ratio_{s}_{d}": round(x, 4) for (s, d), x in zip(CELLS, r)},
                         **{f"test_collisions_{s}_{d}": h for (s, d), h in zip(CELLS, hits)},
                         "test_score": round(score(r), 4)})
    write_csv(args.out / "curves.csv", curves)
    write_csv(args.out / "selected.csv", selected)
    (args.out / "report.md").write_text(report(selected, args))
    print((args.out / "report.md").read_text())
    plot(args.out, curves)


def write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def report(selected: list[dict], args) -> str:
    names = [f"{s} {d}" for s, d in CELLS]
    lines = [f"{args.algo.upper()} recipe `{args.config}`, {args.env_steps:,} env steps per seed; selected on validation "
             f"({args.val_trials} trials per cell, seeds from {args.val_seed}), reported on test seeds "
             f"({args.test_trials} trials per cell, seeds from 0). Ratio = mean sigma / Bug2's on the same trials.", "",
             "| seed | snapshot (env steps) | " + " | ".join(names) + " | collisions | score |",
             "|---|---|" + "---|" * len(names) + "---|---|"]
    for s in selected:
        r = [s[f"test_ratio_{a}_{b}"] for a, b in CELLS]
        c = [s[f"test_collisions_{a}_{b}"] for a, b in CELLS]
        lines.append(f"| {s['seed']} | {s['env_steps']:,} | " + " | ".join(f"{x:.2f}" for x in r)
                     + f" | {' / '.join(map(str, c))} | {s['test_score']:.2f} |")
    if len(selected) > 1:
        med = [statistics.median(s[f"test_ratio_{a}_{b}"] for s in selected) for a, b in CELLS]
        lo = [min(s[f"test_ratio_{a}_{b}"] for s in selected) for a, b in CELLS]
        hi = [max(s[f"test_ratio_{a}_{b}"] for s in selected) for a, b in CELLS]
        coll = [statistics.median(s[f"test_collisions_{a}_{b}"] for s in selected) for a, b in CELLS]
        lines.append("| median [range] | | " + " | ".join(f"{m:.2f} [{a:.2f}, {b:.2f}]" for m, a, b in zip(med, lo, hi))
                     + f" | {' / '.join(f'{c:g}' for c in coll)} | |")
    return "\n".join(lines) + "\n"


def plot(out: Path, curves: list[dict]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("ppo_recipe: matplotlib is not installed; no curves.png")
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for seed in sorted({r["seed"] for r in curves}):
        rows = [r for r in curves if r["seed"] == seed]
        axes[0].plot([r["env_steps"] / 1e6 for r in rows], [r["score"] for r in rows], marker="o", label=f"seed {seed}")
        axes[1].plot([r["loop_minutes"] for r in rows], [r["score"] for r in rows], marker="o", label=f"seed {seed}")
    for ax, label in zip(axes, ["env steps (millions)", "training loop (minutes)"]):
        ax.axhline(1.0, color="grey", linestyle="--", linewidth=1)
        ax.set_xlabel(label)
        ax.set_yscale("log")
    axes[0].set_ylabel("validation: geometric mean of the ratios to Bug2")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)


if __name__ == "__main__":
    main()
