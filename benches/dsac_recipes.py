"""Training recipes for DSAC compared under one protocol: each recipe trained from scratch with
several seeds for the same minutes on one core, snapshots selected on validation seeds, the
selected snapshot scored on test seeds never used for selection, against Bug2 on the same trials.

    python benches/dsac_recipes.py --recipes fixed first-visit visit-continue --minutes 6 --seeds 0 1 2

The recipes (`RECIPES` below) are `huauv train` flag sets; a guarded recipe is scored under the
guard (`guarded:dsac:SNAPSHOT`) and bare, an unguarded one bare. Runs go side by side, one per
core in `--cores`. Writes `curves.csv` (every snapshot's validation ratio), `selected.csv` (the
test figures of each recipe and seed), `report.md` (median and range over seeds) and
`curves.png` into `--out`, after every seed.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import huauv
from sb3_vs_dsac import mean_sigma, median_range, train_dsac, write_csv

# Going on from a distilled student: `--init-from` names the distillation (a benches/distill.py
# folder), and each seed starts from that seed's student at its selected round.
FINETUNE = ("--unguarded", "--scene", "env1,env2", "--config", "assets/train/finetune.toml",
            "--init-actor", "{init}", "--init-log-std", "-3")
RECIPES: dict[str, tuple[str, ...]] = {
    # Issue 16, point 2: when a training episode ends (the bare network).
    "fixed": ("--unguarded", "--episode-end", "fixed"),
    "first-visit": ("--unguarded", "--episode-end", "first-visit"),
    "visit-continue": ("--unguarded", "--episode-end", "visit-continue"),
    # Point 4: more updates per minute from a smaller network (a 128-wide update costs about
    # half a 256-wide one on one core: `huauv bench dsac --hidden 128`; 128 is now the default).
    "fixed-h128": ("--unguarded", "--episode-end", "fixed", "--hidden", "128"),
    "guard-executed-h128": ("--guarded", "--guard-action", "executed", "--hidden", "128"),
    # Point 3: which command the buffer holds where the guard acts.
    "guard-executed": ("--guarded", "--guard-action", "executed"),
    "guard-proposed": ("--guarded", "--guard-action", "proposed"),
    "guard-proposed-penalty": ("--guarded", "--guard-action", "proposed", "--guard-penalty", "-0.1"),
    # Point 4: the network learns to do what the guard did where it acted (scored bare too).
    "guard-imitation": ("--guarded", "--guard-action", "executed", "--guard-imitation", "1.0"),
    # The same at 128 wide with a weight that lets the guard's command win where it acted (at
    # beta 1 the pull on a row is about as large as dQ/da there).
    "guard-imitation-h128": ("--guarded", "--guard-action", "executed", "--guard-imitation", "10", "--hidden", "128"),
    # Training among the risers too (worker i in scene i mod 2: three of five in Env 1).
    "guard-executed-h128-both": ("--guarded", "--guard-action", "executed", "--hidden", "128", "--scene", "env1,env2"),
    "fixed-h128-both": ("--unguarded", "--episode-end", "fixed", "--hidden", "128", "--scene", "env1,env2"),
    # Point 4: a residual policy, the actor correcting pure pursuit, among the risers.
    "guard-residual-h128-both": ("--guarded", "--guard-action", "executed", "--hidden", "128", "--scene", "env1,env2",
                                 "--residual", "pursuit"),
    "residual-h128-both": ("--unguarded", "--episode-end", "fixed", "--hidden", "128", "--scene", "env1,env2",
                           "--residual", "pursuit"),
    # Issue 16: DSAC going on from a distilled student (see FINETUNE), at about TD3+BC's own
    # weighting of the pull towards the buffer's actions (lambda = mean |Q| / 2.5, Q about 10
    # here), and ten times harder.
    "finetune": (*FINETUNE, "--behaviour-imitation", "5"),
    "finetune-bc50": (*FINETUNE, "--behaviour-imitation", "50"),
}
CELLS = [("env1", "air"), ("env1", "water"), ("env2", "air"), ("env2", "water")]


def initial_actor(distillation: Path, seed: int) -> str:
    """The student of `seed` at the round benches/distill.py selected for it bare (on validation)."""
    with open(distillation / "selected.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["policy"] == "distilled, bare" and int(r["seed"]) == seed]
    if not rows:
        raise SystemExit(f"{distillation}/selected.csv names no bare student of seed {seed}")
    return str(distillation / f"seed_{seed}" / "rounds" / f"{int(rows[0]['round']):02d}")


def guarded(recipe: str) -> bool:
    return "--guarded" in RECIPES[recipe]


def validation_ratio(result: dict, bug2_val: dict[tuple[str, str], float]) -> float:
    """The mean over the validation cells of mean sigma / Bug2's on the same trials."""
    return sum(mean_sigma(result, *cell) / b for cell, b in bug2_val.items()) / len(bug2_val)


def train_one(recipe: str, out: Path, minutes: float, seed: int, every_s: float, core: int | None,
              init_from: Path | None = None) -> None:
    if core is not None:
        os.sched_setaffinity(0, {core})
    out.mkdir(parents=True, exist_ok=True)
    flags = RECIPES[recipe]
    if "{init}" in flags:
        if init_from is None:
            raise SystemExit(f"recipe {recipe} starts from a distilled student: give --init-from DISTILLATION")
        flags = tuple(initial_actor(init_from, seed) if f == "{init}" else f for f in flags)
    snaps = train_dsac(out, minutes, seed, every_s, flags, learner=recipe)
    tmp = out / "snapshots.json.tmp"
    tmp.write_text(json.dumps(snaps, indent=1))
    tmp.replace(out / "snapshots.json")


def train_all(args: argparse.Namespace) -> dict[int, list[dict]]:
    """Every recipe and seed, as many at once as there are cores in `--cores` (a core takes the
    next run when its last one ends); returns the snapshots by seed."""
    snaps: dict[int, list[dict]] = {seed: [] for seed in args.seeds}
    jobs = []
    for seed in args.seeds:
        for recipe in args.recipes:
            folder = args.out / f"seed_{seed}" / recipe
            if (folder / "snapshots.json").exists():
                # A run finished before an interruption is kept (delete its folder to retrain it).
                snaps[seed] += json.loads((folder / "snapshots.json").read_text())
            elif not args.evaluate_only:
                jobs.append((seed, recipe, folder))
    free, running = list(args.cores), []
    while jobs or running:
        while jobs and free:
            (seed, recipe, folder), core = jobs.pop(0), free.pop(0)
            cmd = [sys.executable, __file__, "--train-one", recipe, "--seed", str(seed), "--minutes",
                   str(args.minutes), "--every-s", str(args.every_s), "--out", str(folder), "--core", str(core)]
            if args.init_from is not None:
                cmd += ["--init-from", str(args.init_from)]
            running.append((subprocess.Popen(cmd), seed, folder, core))
        time.sleep(1.0)
        for job in [j for j in running if j[0].poll() is not None]:
            proc, seed, folder, core = job
            running.remove(job)
            free.append(core)
            if proc.returncode != 0:
                raise SystemExit(f"training into {folder} failed (exit {proc.returncode})")
            snaps[seed] += json.loads((folder / "snapshots.json").read_text())
    for seed in snaps:
        # In recipe order, whichever run ended first.
        snaps[seed].sort(key=lambda s: (args.recipes.index(s["learner"]), s["minutes"]))
    return snaps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipes", nargs="+", choices=sorted(RECIPES), default=["fixed", "first-visit", "visit-continue"])
    p.add_argument("--minutes", type=float, default=6.0, help="training wall-clock per recipe and seed, one core")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--every-s", type=float, default=75.0, help="seconds between snapshots")
    p.add_argument("--cores", type=int, nargs="+", default=[0, 1], help="runs side by side, one per core")
    p.add_argument("--val-seed", type=int, default=1_000_000, help="validation seeds: from this one up")
    p.add_argument("--val-trials", type=int, default=20)
    p.add_argument("--val-scenes", nargs="+", default=["env1"], choices=["env1", "env2"],
                   help="validation scenes; a snapshot's score is the mean of its ratios to Bug2 over the cells")
    p.add_argument("--val-domains", nargs="+", default=["air"], choices=["air", "water"],
                   help="validation domains (water: zero-shot on sonar, as the test cells)")
    p.add_argument("--modes", nargs="+", default=["guarded", "bare"], choices=["guarded", "bare"],
                   help="how a guarded recipe is validated and tested: under the guard, bare, or both")
    p.add_argument("--references", nargs="*", default=[], metavar="POLICY",
                   help="policies scored beside the recipes on the same validation and test trials "
                        "(for example guarded:dsac, the shipped policy, and guarded:pursuit)")
    p.add_argument("--test-seed", type=int, default=0, help="test seeds (`huauv eval`'s default)")
    p.add_argument("--test-trials", type=int, default=40)
    p.add_argument("--out", type=Path, default=Path("runs/dsac_recipes"))
    p.add_argument("--train-only", action="store_true",
                   help="train the runs not yet trained and stop (a later call evaluates them all)")
    p.add_argument("--evaluate-only", action="store_true",
                   help="evaluate the runs already trained, and train none (a recipe may then have fewer seeds)")
    p.add_argument("--init-from", type=Path,
                   help="a benches/distill.py folder: the `finetune` recipes start each seed from its selected student")
    p.add_argument("--train-one", choices=sorted(RECIPES), help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    p.add_argument("--core", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.train_one:
        train_one(args.train_one, args.out, args.minutes, args.seed, args.every_s, args.core, args.init_from)
        return
    if not set(args.cores) <= os.sched_getaffinity(0):
        raise SystemExit(f"--cores {args.cores}: this process may run on cores {sorted(os.sched_getaffinity(0))}")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.train_only:
        train_all(args)
        return
    # Evaluation on the same cores as training, one thread per core given.
    threads = len(args.cores)
    val = dict(scenes=args.val_scenes, domains=args.val_domains, trials=args.val_trials, horizon=5000, seed=args.val_seed,
               force=True, progress=False, threads=threads)
    test = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=args.test_trials, horizon=5000,
                seed=args.test_seed, force=True, progress=False, threads=threads)
    bug2_result = huauv.evaluate(huauv.policy("bug2"), out=args.out / "eval" / "bug2_val", **val)
    bug2_val = {(scene, domain): mean_sigma(bug2_result, scene, domain)
                for scene in args.val_scenes for domain in args.val_domains}
    bug2 = huauv.evaluate(huauv.policy("bug2"), out=args.out / "eval" / "bug2_test", **test)
    snaps, rows = [], []
    refs = []
    for name in args.references:
        folder = name.replace(":", "_").replace("/", "_")
        r = huauv.evaluate(huauv.policy(name), out=args.out / "eval" / f"val_ref_{folder}", **val)
        refs.append({"policy": name, "val_ratio": round(validation_ratio(r, bug2_val), 4),
                     "val_collisions": sum(t["collided"] for t in r["trials"])})
        r = huauv.evaluate(huauv.policy(name), out=args.out / "eval" / f"test_ref_{folder}", **test)
        for c in r["cells"]:
            rows.append({"recipe": name, "evaluated": "reference", "seed": "", "minutes": "", "env_steps": "",
                         "updates": "", "scene": c["scene"], "domain": c["domain"],
                         "ratio_to_bug2": round(c["mean_sigma"] / mean_sigma(bug2, c["scene"], c["domain"]), 3),
                         "collisions": c["collisions"], "trials": c["trials"]})
        print(f"{name}: {refs[-1]['val_ratio']:.3f} x Bug2 (validation)", flush=True)
    args.reference_scores = refs
    trained = train_all(args)
    for seed in args.seeds:
        seed_snaps = trained[seed]
        for k, snap in enumerate(seed_snaps):
            # A guarded recipe is validated both ways, so that its bare figures come from the
            # snapshot that is best bare, not from the one that is best under the guard.
            ways = [("", "guarded:"), ("_bare", "")] if guarded(snap["learner"]) else [("", "")]
            if guarded(snap["learner"]) and "guarded" not in args.modes:
                ways = [("_bare", "")]
            if guarded(snap["learner"]) and "bare" not in args.modes:
                ways = [("", "guarded:")]
            for suffix, prefix in ways:
                r = huauv.evaluate(huauv.policy(f"{prefix}dsac:{snap['path']}"),
                                   out=args.out / "eval" / f"val{suffix}_{snap['learner']}_s{seed}_{k}", **val)
                snap[f"val_ratio{suffix}"] = round(validation_ratio(r, bug2_val), 4)
                snap[f"val_collisions{suffix}"] = sum(t["collided"] for t in r["trials"])
            score = snap.get("val_ratio", snap.get("val_ratio_bare"))
            print(f"{snap['learner']} seed {seed}, {snap['minutes']:.1f} min: {score:.3f} x Bug2 "
                  f"(validation)", flush=True)
        for recipe in args.recipes:
            mine = [s for s in seed_snaps if s["learner"] == recipe]
            if not mine:
                print(f"{recipe} seed {seed}: no snapshot within {args.minutes:g} minutes", flush=True)
                continue
            modes = [("bare", "dsac:", "val_ratio_bare" if guarded(recipe) else "val_ratio")]
            if guarded(recipe):
                modes = [m for m in [("guarded", "guarded:dsac:", "val_ratio"), *modes] if m[0] in args.modes]
            for mode, prefix, key in modes:
                best = min(mine, key=lambda s: s[key])
                r = huauv.evaluate(huauv.policy(prefix + best["path"]),
                                   out=args.out / "eval" / f"test_{recipe}_{mode}_s{seed}", **test)
                for c in r["cells"]:
                    rows.append({"recipe": recipe, "evaluated": mode, "seed": seed, "minutes": round(best["minutes"], 1),
                                 "env_steps": best["env_steps"], "updates": best["updates"], "scene": c["scene"],
                                 "domain": c["domain"],
                                 "ratio_to_bug2": round(c["mean_sigma"] / mean_sigma(bug2, c["scene"], c["domain"]), 3),
                                 "collisions": c["collisions"], "trials": c["trials"]})
        snaps += seed_snaps
        write_csv(args.out / "curves.csv", snaps)
        write_csv(args.out / "selected.csv", rows)
        report(args, snaps, rows)
    plot(args, snaps)


def report(args: argparse.Namespace, snaps: list[dict], rows: list[dict]) -> None:
    # With --evaluate-only, the minutes are the runs' own, not the flag's.
    minutes = max((s["minutes"] for s in snaps), default=0.0) if args.evaluate_only else args.minutes
    lines = [f"# DSAC recipes: {minutes:.0f} minutes each on one core, seeds {', '.join(map(str, args.seeds))}", "",
             f"Training in air, K = 5 workers, in the scenes the recipe names (Env 1 unless it says `both`). "
             f"The best snapshot per recipe, seed and way of evaluating (bare or under the guard) on validation "
             f"seeds {args.val_seed}+ ({args.val_trials} trials per cell in {val_cells(args)}), scored on test seeds {args.test_seed}+ "
             f"({args.test_trials} trials per cell): mean sigma / Bug2's on the same trials, median [min, max] over "
             "training seeds; collisions summed over seeds and cells.", "",
             "| recipe | evaluated | seeds | env1 air | env1 water | env2 air | env2 water | collisions |",
             "|---|---|---|---|---|---|---|---|"]
    for recipe in [*args.recipes, *args.references]:
        for mode in ("bare", "guarded", "reference"):
            mine = [r for r in rows if r["recipe"] == recipe and r["evaluated"] == mode]
            if not mine:
                continue
            ratios = [median_range([r["ratio_to_bug2"] for r in mine if (r["scene"], r["domain"]) == c], 2)
                      for c in CELLS]
            n_seeds = len({r["seed"] for r in mine}) if mode != "reference" else ""
            collided, trials = sum(r["collisions"] for r in mine), sum(r["trials"] for r in mine)
            lines.append(f"| {recipe} | {mode} | {n_seeds} | {' | '.join(ratios)} | {collided} / {trials} |")
    if getattr(args, "reference_scores", None):
        lines += ["", "References on the same validation trials: "
                  + "; ".join(f"`{r['policy']}` {r['val_ratio']:.3f} ({r['val_collisions']} collisions)"
                              for r in args.reference_scores) + "."]
    lines += ["", f"Validation curves: mean sigma / Bug2 of every snapshot ({val_cells(args)}, mean of the ratios); "
              "a guarded recipe's snapshots under the guard, then bare.", "",
              "| recipe | seed | minutes | env steps | updates | ratio to Bug2 | collisions | bare | bare collisions |",
              "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {s['learner']} | {s['seed']} | {s['minutes']:.1f} | {s['env_steps']} | {s['updates']} | "
              f"{s.get('val_ratio', '')} | {s.get('val_collisions', '')} | {s.get('val_ratio_bare', '')} | "
              f"{s.get('val_collisions_bare', '')} |" for s in snaps]
    tmp = args.out / "report.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(args.out / "report.md")


def val_cells(args: argparse.Namespace) -> str:
    scenes = " and ".join(scene.replace("env", "Env ") for scene in args.val_scenes)
    return f"{scenes}, {' and '.join(args.val_domains)}"


def plot(args: argparse.Namespace, snaps: list[dict]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no curves.png")
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, recipe in enumerate(args.recipes):
        colour = f"C{i}"
        for k, seed in enumerate(sorted({s["seed"] for s in snaps if s["learner"] == recipe})):
            ss = [s for s in snaps if s["learner"] == recipe and s["seed"] == seed]
            ax.plot([s["minutes"] for s in ss], [s.get("val_ratio", s.get("val_ratio_bare")) for s in ss], "o-", ms=3, color=colour, alpha=0.8,
                    label=recipe if k == 0 else None)
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_xlabel("training minutes (one core)")
    ax.set_ylabel(f"mean sigma / Bug2 (validation, {val_cells(args)})")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=110)


if __name__ == "__main__":
    main()
