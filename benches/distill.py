"""Distils a teacher into bare actors with `huauv distill` (DAgger), several seeds, and scores them
under this project's protocol (python benches/distill.py --seeds 0 1 2 --out runs/distill):

- every round's student, bare (or under the guard, `--select guarded`), on the four-cell
  validation (seeds 1,000,000+, 20 trials per cell, the score the mean of the four ratios to
  Bug2 on the same trials);
- the best round of each seed on the test seeds (0+, `--test-trials` per cell, never used for
  selection), bare and under the guard, beside the references (`--references`) on the same
  trials.

Writes curves.csv (every round), selected.csv (the test rows), report.md and curves.png in
--out. Runs go side by side, one per core (`--cores`); the distillation flags after `--` go to
every run (for example `-- --rounds 15 --steps-per-round 50000`).

With `--reuse`, an evaluation whose folder already holds its result (result.json, written
atomically after each evaluation) is read back instead of run again: so the seeds already
distilled can be scored on one core while the last one still distils on the other
(`--seeds 2 --distil-only --cores 0` beside `--seeds 0 1 --cores 1 --reuse`), and a final run over
all seeds with `--reuse` scores only what is new.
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benches"))
import huauv  # noqa: E402
from sb3_vs_dsac import mean_sigma, write_csv  # noqa: E402

CELLS = [(s, d) for s in ("env1", "env2") for d in ("air", "water")]


def huauv_binary() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "huauv"


def distil_all(args: argparse.Namespace, extra: list[str]) -> None:
    """The seeds not yet distilled, one run per core at a time."""
    todo = [s for s in args.seeds if not (args.out / f"seed_{s}" / "rounds.csv").exists()]
    running: list[tuple[subprocess.Popen, int]] = []
    free = list(args.cores)
    while todo or running:
        while todo and free:
            seed, core = todo.pop(0), free.pop(0)
            run_dir = args.out / f"seed_{seed}"
            cmd = ["taskset", "-c", str(core), str(huauv_binary()), "distill", "--teacher", args.teacher,
                   "--student", args.student, "--out", str(run_dir), "--seed", str(seed), *extra]
            print(" ".join(cmd), flush=True)
            log = open(args.out / f"seed_{seed}.log", "w")
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), core))
        proc, core = running.pop(0)
        if proc.wait() != 0:
            raise SystemExit(f"distill failed (exit {proc.returncode}); see {args.out}/seed_*.log")
        free.append(core)


def evaluate(policy: str, folder: Path, reuse: bool, **settings) -> dict:
    """`huauv.evaluate` into `folder`, or its saved result there with `reuse`."""
    saved = folder / "result.json"
    if reuse and saved.exists():
        return json.loads(saved.read_text())
    result = huauv.evaluate(huauv.policy(policy), out=folder, **settings)
    kept = {k: result[k] for k in ("cells", "trials")}
    partial = saved.with_suffix(".json.partial")
    partial.write_text(json.dumps(kept))
    os.replace(partial, saved)
    return kept


def ratios(result: dict, bug2: dict) -> list[float]:
    return [mean_sigma(result, *c) / mean_sigma(bug2, *c) for c in CELLS]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--teacher", default="guarded:dsac")
    p.add_argument("--student", default="dsac")
    p.add_argument("--cores", type=int, nargs="+", default=[0, 1])
    p.add_argument("--val-seed", type=int, default=1_000_000)
    p.add_argument("--val-trials", type=int, default=20)
    p.add_argument("--test-seed", type=int, default=0)
    p.add_argument("--test-trials", type=int, default=100)
    p.add_argument("--references", nargs="*", default=["guarded:dsac", "guarded:pursuit", "dsac"], metavar="POLICY",
                   help="policies scored beside the students on the same trials (none: `--references` alone)")
    p.add_argument("--from-round", type=int, default=0,
                   help="validate only the rounds from this one on (the best were rounds 12-14 of 15 in every run so far)")
    p.add_argument("--out", type=Path, default=Path("runs/distill"))
    p.add_argument("--select", choices=["bare", "guarded"], default="bare",
                   help="score the rounds on validation bare (dsac:ROUND) or under the guard (guarded:dsac:ROUND)")
    p.add_argument("--reuse", action="store_true", help="read back evaluations already saved in --out/eval")
    p.add_argument("--distil-only", action="store_true", help="distil the seeds not yet distilled and stop")
    args, extra = p.parse_known_args()
    extra = [a for a in extra if a != "--"]
    args.out.mkdir(parents=True, exist_ok=True)
    distil_all(args, extra)
    if args.distil_only:
        return
    threads = len(args.cores)
    val = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=args.val_trials, horizon=5000,
               seed=args.val_seed, force=True, progress=False, threads=threads)
    test = dict(val, trials=args.test_trials, seed=args.test_seed)
    ev = args.out / "eval"
    bug2_val = evaluate("bug2", ev / "bug2_val", args.reuse, **val)
    bug2_test = evaluate("bug2", ev / "bug2_test", args.reuse, **test)
    curves, rows = [], []

    def test_row(label: str, seed, round_, policy: str, folder: str) -> None:
        r = evaluate(policy, ev / folder, args.reuse, **test)
        rr = ratios(r, bug2_test)
        rows.append(dict(policy=label, seed=seed, round=round_, env1_air=round(rr[0], 3), env1_water=round(rr[1], 3),
                         env2_air=round(rr[2], 3), env2_water=round(rr[3], 3),
                         collisions=sum(c["collisions"] for c in r["cells"]),
                         trials=sum(c["trials"] for c in r["cells"])))
        print(rows[-1], flush=True)

    for name in args.references:
        r = evaluate(name, ev / f"val_ref_{name.replace(':', '_')}", args.reuse, **val)
        curves.append(dict(policy=name, seed="", round="", val_ratio=round(statistics.fmean(ratios(r, bug2_val)), 4),
                           val_collisions=sum(t["collided"] for t in r["trials"])))
        print(curves[-1], flush=True)
        test_row(name, "", "", name, f"test_ref_{name.replace(':', '_')}")
    # The rounds are scored as they will be used: `dsac:ROUND`, or `guarded:dsac:ROUND`.
    guard, guard_folder = ("guarded:", "guarded_") if args.select == "guarded" else ("", "")
    for seed in args.seeds:
        rounds = [f for f in sorted((args.out / f"seed_{seed}" / "rounds").iterdir()) if int(f.name) >= args.from_round]
        mine = []
        for folder in rounds:
            val_folder = ev / f"val_{guard_folder}s{seed}_{folder.name}"
            r = evaluate(f"{guard}dsac:{folder}", val_folder, args.reuse, **val)
            mine.append(dict(policy=f"distilled, {args.select}", seed=seed, round=int(folder.name),
                             val_ratio=round(statistics.fmean(ratios(r, bug2_val)), 4),
                             val_collisions=sum(t["collided"] for t in r["trials"]), path=str(folder)))
            print(mine[-1], flush=True)
        curves += mine
        best = min(mine, key=lambda s: s["val_ratio"])
        test_row("distilled, bare", seed, best["round"], f"dsac:{best['path']}", f"test_s{seed}")
        test_row("distilled, under the guard", seed, best["round"], f"guarded:dsac:{best['path']}",
                 f"test_guarded_s{seed}")
        write_csv(args.out / "curves.csv", curves)
        write_csv(args.out / "selected.csv", rows)
    report(args, curves, rows)
    plot(args, curves)


def report(args: argparse.Namespace, curves: list[dict], rows: list[dict]) -> None:
    keys = ["env1_air", "env1_water", "env2_air", "env2_water"]
    lines = [f"# Distilled from {args.teacher} (student from {args.student}), seeds {args.seeds}", "",
             f"Test seeds {args.test_seed}+, {args.test_trials} trials per cell; mean sigma over Bug2's on the same "
             "trials; distilled rows: median [min, max] over the seeds, each at its best validation round.", "",
             "| policy | Env 1 air | Env 1 water | Env 2 air | Env 2 water | collisions |", "|---|---|---|---|---|---|"]
    for label in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == label]
        cells = []
        for k in keys:
            v = sorted(r[k] for r in mine)
            cells.append(f"{v[0]:.2f}" if len(v) == 1 else f"{statistics.median(v):.2f} [{v[0]:.2f}, {v[-1]:.2f}]")
        coll = f"{sum(r['collisions'] for r in mine)} / {sum(r['trials'] for r in mine)}"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {coll} |")
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def plot(args: argparse.Namespace, curves: list[dict]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no curves.png")
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for seed in args.seeds:
        mine = [c for c in curves if c["seed"] == seed]
        ax.plot([c["round"] for c in mine], [c["val_ratio"] for c in mine], marker="o", label=f"seed {seed}")
    for c in curves:
        if c["seed"] == "":
            ax.axhline(c["val_ratio"], ls="--", lw=0.8, color="grey")
            ax.text(0, c["val_ratio"], c["policy"], fontsize=7, va="bottom")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("DAgger round")
    ax.set_ylabel("validation mean sigma / Bug2's (4 cells)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=120)


if __name__ == "__main__":
    main()
