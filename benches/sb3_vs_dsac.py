"""An independent learner on the same task: Stable-Baselines3's SAC on the native vector env
against `huauv train` (DSAC), for the same wall-clock budget, both scored against Bug2.

    python benches/sb3_vs_dsac.py --minutes 12 --seeds 0 1 2 --out runs/sb3_vs_dsac

Both train the bare network (no safety guard) in Env 1 in air, 2000-step episodes, approach
shaping 2 per metre, 5 parallel environments (DSAC's K = 5 workers). With two or more cores
the two learners train side by side, each pinned to a core of its own (`--cores`), so both get
the same hardware for the same minutes; otherwise one after the other. Snapshots (every
`--every-s`) are scored on *validation* seeds (`--val-seed`, 20 trials, Env 1 air) as
mean-sigma ratios to Bug2 on the same seeds; the best snapshot of each learner and seed is then
scored on *test* seeds (`--test-seed`, 100 trials, all four cells) never used for selection.
Writes `curves.csv`, `selected.csv`, `report.md` (per seed, then the median and range over
seeds) and `curves.png` (if matplotlib is installed) into `--out`.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import huauv
from snapshots import export_while_training, sb3_callback

REPO = Path(__file__).resolve().parents[1]
EXE = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release" / "huauv"
LEARNERS = ("dsac", "sb3-sac")


def mean_sigma(result: dict, scene: str = "env1", domain: str = "air") -> float:
    return next(c["mean_sigma"] for c in result["cells"] if c["scene"] == scene and c["domain"] == domain)


def train_sb3(out: Path, minutes: float, seed: int, every_s: float) -> list[dict]:
    import torch
    from stable_baselines3 import SAC

    from huauv.sb3 import HuauvVecEnv

    # One thread: on this machine's cores two torch threads are ~10x slower than one.
    torch.set_num_threads(1)
    env = HuauvVecEnv(num_envs=5, scene="env1", domain="air", horizon_steps=2000, approach_reward_per_m=2.0, threads=1)
    env.seed(seed)
    model = SAC("MlpPolicy", env, learning_starts=5000, seed=seed, device="cpu", verbose=0)
    snaps: list[dict] = []
    model.learn(total_timesteps=10**9, callback=sb3_callback(out, minutes, every_s, "sb3-sac", seed, snaps))
    return snaps


def train_dsac(out: Path, minutes: float, seed: int, every_s: float, flags: tuple[str, ...] = ("--unguarded",),
               learner: str = "dsac") -> list[dict]:
    """`huauv train FLAGS` for `minutes`, exporting a snapshot every `every_s` seconds."""
    run = out / "run"
    cmd = [str(EXE), "train", *flags, "--seed", str(seed), "--out", str(run), "--episodes", "1000000",
           "--checkpoint-every", "2000"]
    return export_while_training(EXE, cmd, run, out, minutes, every_s, learner, seed)


def train_one(learner: str, out: Path, minutes: float, seed: int, every_s: float, core: int | None) -> None:
    """One learner, one seed, in this process (and its children), pinned to `core` if given."""
    if core is not None:
        os.sched_setaffinity(0, {core})
    out.mkdir(parents=True, exist_ok=True)
    train = train_dsac if learner == "dsac" else train_sb3
    snaps = train(out, minutes, seed, every_s)
    tmp = out / "snapshots.json.tmp"
    tmp.write_text(json.dumps(snaps, indent=1))
    tmp.replace(out / "snapshots.json")


def train_seed(args: argparse.Namespace, seed: int) -> list[dict]:
    """Both learners for one seed: side by side on their own cores, or one after the other."""
    cores = args.cores if len(args.cores) >= len(LEARNERS) else [None] * len(LEARNERS)
    side_by_side = cores[0] is not None
    procs = []
    for learner, core in zip(LEARNERS, cores):
        folder = args.out / f"seed_{seed}" / learner
        cmd = [sys.executable, __file__, "--train-one", learner, "--seed", str(seed), "--minutes", str(args.minutes),
               "--every-s", str(args.every_s), "--out", str(folder)]
        if core is not None:
            cmd += ["--core", str(core)]
        proc = subprocess.Popen(cmd)
        if not side_by_side:
            proc.wait()
        procs.append((proc, folder))
    snaps = []
    for proc, folder in procs:
        if proc.wait() != 0:
            raise SystemExit(f"training into {folder} failed (exit {proc.returncode})")
        snaps += json.loads((folder / "snapshots.json").read_text())
    return snaps


def scorer(snap: dict):
    if snap["learner"] == "dsac":
        return huauv.policy(f"dsac:{snap['path']}"), None
    from stable_baselines3 import SAC

    model = SAC.load(snap["path"], device="cpu")
    return (lambda obs: model.predict(obs, deterministic=True)[0]), "sb3-sac"


def median_range(values: list[float], digits: int = 3) -> str:
    return f"{statistics.median(values):.{digits}f} [{min(values):.{digits}f}, {max(values):.{digits}f}]"


def write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        # The union of the rows' keys in first-seen order (a guarded recipe's rows have more).
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for row in rows for k in row)))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def plot(snaps: list[dict], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no curves.png")
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"dsac": "tab:blue", "sb3-sac": "tab:orange"}
    for learner in LEARNERS:
        for k, seed in enumerate(sorted({s["seed"] for s in snaps if s["learner"] == learner})):
            ss = [s for s in snaps if s["learner"] == learner and s["seed"] == seed]
            label = learner if k == 0 else None
            axes[0].plot([s["minutes"] for s in ss], [s["val_ratio"] for s in ss], "o-", ms=3, color=colours[learner],
                         alpha=0.8, label=label)
            axes[1].plot([s["env_steps"] for s in ss], [s["val_ratio"] for s in ss], "o-", ms=3,
                         color=colours[learner], alpha=0.8, label=label)
    for ax, xl in zip(axes, ["training minutes (one core each)", "environment steps"]):
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_xlabel(xl)
        ax.set_ylabel("mean sigma / Bug2 (validation, Env 1 air)")
        ax.set_yscale("log")
        ax.legend()
    fig.suptitle("Unguarded SB3 SAC and huauv DSAC, one line per training seed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=12.0, help="training wall-clock per learner and seed")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--every-s", type=float, default=90.0, help="seconds between snapshots")
    p.add_argument("--cores", type=int, nargs="*", default=[0, 1],
                   help="one core per learner, side by side (give none to train one after the other)")
    p.add_argument("--val-seed", type=int, default=101)
    p.add_argument("--val-trials", type=int, default=20)
    p.add_argument("--test-trials", type=int, default=100)
    p.add_argument("--test-seed", type=int, default=202)
    p.add_argument("--out", type=Path, default=Path("runs/sb3_vs_dsac"))
    p.add_argument("--train-one", choices=LEARNERS, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    p.add_argument("--core", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.train_one:
        train_one(args.train_one, args.out, args.minutes, args.seed, args.every_s, args.core)
        return
    if len(args.cores) >= len(LEARNERS) and not set(args.cores[:2]) <= os.sched_getaffinity(0):
        raise SystemExit(f"--cores {args.cores}: this process may run on cores {sorted(os.sched_getaffinity(0))}")
    args.out.mkdir(parents=True, exist_ok=True)

    val = dict(scenes=["env1"], domains=["air"], trials=args.val_trials, horizon=5000, seed=args.val_seed,
               force=True, progress=False)
    test = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=args.test_trials, horizon=5000,
                seed=args.test_seed, force=True, progress=False)
    bug2_val = mean_sigma(huauv.evaluate(huauv.policy("bug2"), out=args.out / "eval" / "bug2_val", **val))
    bug2 = huauv.evaluate(huauv.policy("bug2"), out=args.out / "eval" / "bug2_test", **test)
    snaps, rows = [], []
    for seed in args.seeds:
        seed_snaps = train_seed(args, seed)
        for k, snap in enumerate(seed_snaps):
            policy, name = scorer(snap)
            r = huauv.evaluate(policy, out=args.out / "eval" / f"val_{snap['learner']}_s{seed}_{k}", name=name, **val)
            snap["val_ratio"] = round(mean_sigma(r) / bug2_val, 4)
            snap["val_collisions"] = sum(t["collided"] for t in r["trials"])
            print(f"{snap['learner']} seed {seed}, {snap['minutes']:.1f} min: {snap['val_ratio']:.3f} x Bug2 "
                  f"(validation)", flush=True)
        for learner in LEARNERS:
            mine = [s for s in seed_snaps if s["learner"] == learner]
            if not mine:
                print(f"{learner} seed {seed}: no snapshot within {args.minutes:g} minutes", flush=True)
                continue
            best = min(mine, key=lambda s: s["val_ratio"])
            policy, name = scorer(best)
            r = huauv.evaluate(policy, out=args.out / "eval" / f"test_{learner}_s{seed}", name=name, **test)
            for c in r["cells"]:
                rows.append({"learner": learner, "seed": seed, "minutes": round(best["minutes"], 1),
                             "env_steps": best["env_steps"], "scene": c["scene"], "domain": c["domain"],
                             "ratio_to_bug2": round(c["mean_sigma"] / mean_sigma(bug2, c["scene"], c["domain"]), 3),
                             "collisions": c["collisions"], "trials": c["trials"]})
        snaps += seed_snaps
        # Written after every seed, so a run cut short keeps what it has.
        write_csv(args.out / "curves.csv", snaps)
        write_csv(args.out / "selected.csv", rows)
    plot(snaps, args.out / "curves.png")

    lines = [f"# SB3 SAC against huauv DSAC: {args.minutes:g} minutes each, seeds {', '.join(map(str, args.seeds))}", "",
             "Both unguarded, Env 1 air, 5 parallel envs, "
             + ("side by side, one core each." if len(args.cores) >= 2 else "one after the other."), "",
             f"Selected snapshots (best on validation seed {args.val_seed}, {args.val_trials} trials, Env 1 air) on "
             f"test seed {args.test_seed}, {args.test_trials} trials per cell: mean sigma / Bug2's on the same seeds, "
             "median [min, max] over training seeds; collisions summed over seeds.", "",
             "| learner | env1 air | env1 water | env2 air | env2 water | collisions | env steps at selection |",
             "|---|---|---|---|---|---|---|"]
    cells = [("env1", "air"), ("env1", "water"), ("env2", "air"), ("env2", "water")]
    for learner in LEARNERS:
        mine = [r for r in rows if r["learner"] == learner]
        if not mine:
            continue
        ratios = [median_range([r["ratio_to_bug2"] for r in mine if (r["scene"], r["domain"]) == c]) for c in cells]
        collided = sum(r["collisions"] for r in mine)
        trials = sum(r["trials"] for r in mine)
        steps = median_range([float(s["env_steps"]) for s in snaps if s["learner"] == learner
                              and s["path"] in {b["path"] for b in best_snaps(snaps, learner)}], digits=0)
        lines.append(f"| {learner} | {' | '.join(ratios)} | {collided} / {trials} | {steps} |")
    lines += ["", "Validation curves: mean sigma / Bug2 per snapshot.", "",
              "| learner | seed | minutes | env steps | updates | ratio to Bug2 | collisions |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {s['learner']} | {s['seed']} | {s['minutes']:.1f} | {s['env_steps']} | {s['updates']} | "
              f"{s['val_ratio']:.3f} | {s['val_collisions']} |" for s in snaps]
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def best_snaps(snaps: list[dict], learner: str) -> list[dict]:
    """The snapshot selected on validation for each seed of `learner`."""
    seeds = sorted({s["seed"] for s in snaps if s["learner"] == learner})
    return [min((s for s in snaps if s["learner"] == learner and s["seed"] == seed), key=lambda s: s["val_ratio"])
            for seed in seeds]


if __name__ == "__main__":
    main()
