"""Learning curves side by side (issue 36, point 5): the ratio to Bug2 on validation seeds against
environment steps and against wall-clock minutes, three training seeds per learner, each seed
trained for the same minutes on the same machine, the seeds side by side.

    python benches/learner_curves.py train --learner sb3-ppo --minutes 12 --out runs/curves/sb3-ppo
    python benches/learner_curves.py train --learner dsac-vector --minutes 12 --out runs/curves/dsac-vector
    python benches/learner_curves.py train --learner dsac --minutes 12 --out runs/curves/dsac
    python benches/learner_curves.py plot --runs runs/curves/sb3-ppo runs/curves/dsac-vector \\
        runs/curves/dsac --ppo docs/data/ppo/recipes/M1/curves.csv --out docs/data/curves

Learners, all bare (no guard, no teacher), trained in air on Env 1 and Env 2:
- `sb3-ppo`: Stable-Baselines3's PPO (an implementation nobody here wrote) on the native vector
  env through `huauv.sb3.HuauvVecEnv`, 32 envs per scene, one torch thread, SB3's defaults except
  the batch (256 steps x 64 envs = 16,384 transitions, 4 epochs of 8 minibatches, as PPO's M1
  recipe), the task's reward with M1's training settings (1,000-step episodes, collision -300,
  approach shaping 2 per metre of progress). It sees the full LiDAR in every env: the Python
  env has no narrowed view, which PPO's runs give half their envs.
- `dsac-vector`: `huauv train --algo dsac --envs 256` with docs/data/dsac_vector/run.toml (DSAC
  at scale: batch 256, 1/32 updates per env step, 1,000-step episodes).
- `dsac`: today's DSAC, `huauv train --unguarded` (the paper's K workers sharing one replay
  buffer), its defaults.

A snapshot every `--every-s` seconds (`huauv export-policy` of the latest checkpoint for DSAC;
SB3's own `save`); each is scored, bare, on `--val-trials` (20) trials per cell on seeds from
`--val-seed` (1,000,000), all four cells (water zero-shot), paired with Bug2 on the same seeds:
the score is the geometric mean of the four mean-sigma ratios (benches/ppo_recipe.py's). `train`
writes `curves.csv` (learner, seed, minutes, env steps, four ratios, four collision counts,
score) into its `--out`; `plot` draws every learner's curves (PPO's from a ppo_recipe
curves.csv, whose minutes are its training loop's) into `learners.png` and `learners.csv`.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

from ppo_recipe import CELLS, EXE, REPO, evaluate, ratios, score, write_csv
from snapshots import export_while_training, sb3_callback

LEARNERS = ("sb3-ppo", "dsac-vector", "dsac")
LABELS = {"sb3-ppo": "SB3's PPO (64 envs)", "dsac-vector": "huauv DSAC at scale (256 envs)",
          "dsac": "huauv DSAC, K workers (today's)", "ppo (M1)": "huauv PPO, recipe M1 (256 envs)"}
DSAC_VECTOR_CONFIG = REPO / "docs" / "data" / "dsac_vector" / "run.toml"


class TwoScenes:
    """SB3's VecEnv over one HuauvVecEnv per scene, side by side (SB3 takes one VecEnv)."""

    def __new__(cls, per_scene: int, seed: int, **settings):
        import numpy as np
        from stable_baselines3.common.vec_env.base_vec_env import VecEnv

        from huauv.sb3 import HuauvVecEnv

        class _TwoScenes(VecEnv):
            def __init__(self):
                self.parts = [HuauvVecEnv(num_envs=per_scene, scene=s, domain="air", threads=1, **settings)
                              for s in ("env1", "env2")]
                for k, part in enumerate(self.parts):
                    part.seed(seed * 1000 + k * per_scene)
                first = self.parts[0]
                super().__init__(2 * per_scene, first.observation_space, first.action_space)

            def reset(self):
                return np.concatenate([p.reset() for p in self.parts])

            def step_async(self, actions):
                for k, p in enumerate(self.parts):
                    p.step_async(actions[k * per_scene:(k + 1) * per_scene])

            def step_wait(self):
                out = [p.step_wait() for p in self.parts]
                return (np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out]),
                        np.concatenate([o[2] for o in out]), [i for o in out for i in o[3]])

            def close(self):
                for p in self.parts:
                    p.close()

            def get_attr(self, name, indices=None):
                return [a for p in self.parts for a in p.get_attr(name)]

            def set_attr(self, name, value, indices=None):
                for p in self.parts:
                    p.set_attr(name, value)

            def env_method(self, name, *args, indices=None, **kwargs):
                return [r for p in self.parts for r in p.env_method(name, *args, **kwargs)]

            def env_is_wrapped(self, wrapper_class, indices=None):
                return [False] * self.num_envs

            def seed(self, seed=None):
                return [None] * self.num_envs

        return _TwoScenes()


def train_sb3_ppo(out: Path, minutes: float, seed: int, every_s: float) -> list[dict]:
    import torch
    from stable_baselines3 import PPO

    # One thread: on this machine's cores two torch threads are slower than one.
    torch.set_num_threads(1)
    env = TwoScenes(32, seed, horizon_steps=1000, collision_reward=-300.0, approach_reward_per_m=2.0,
                    approach_discount=1.0)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=2048, n_epochs=4, seed=seed, device="cpu", verbose=0)
    snaps: list[dict] = []
    model.learn(total_timesteps=10**10, callback=sb3_callback(out, minutes, every_s, "sb3-ppo", seed, snaps))
    return snaps


def train_dsac(out: Path, minutes: float, seed: int, every_s: float, learner: str, exe: Path) -> list[dict]:
    """`huauv train` for `minutes`, exporting the latest checkpoint every `every_s` seconds."""
    run = out / "run"
    common = ["--scene", "env1,env2", "--domain", "air", "--seed", str(seed), "--out", str(run)]
    if learner == "dsac-vector":
        cmd = [str(exe), "train", "--algo", "dsac", "--envs", "256", "--env-steps", str(10**10),
               "--config", str(DSAC_VECTOR_CONFIG), *common]
    else:
        cmd = [str(exe), "train", "--unguarded", "--episodes", "100000000", "--checkpoint-every", "2000", *common]
    return export_while_training(exe, cmd, run, out, minutes, every_s, learner, seed)


def train_one(args) -> None:
    out = args.out / f"seed_{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    if args.learner == "sb3-ppo":
        snaps = train_sb3_ppo(out, args.minutes, args.seed, args.every_s)
    else:
        snaps = train_dsac(out, args.minutes, args.seed, args.every_s, args.learner, args.exe)
    tmp = out / "snapshots.json.tmp"
    tmp.write_text(json.dumps(snaps, indent=1))
    tmp.replace(out / "snapshots.json")


def score_snapshot(args, snap: dict, val_bug2: Path) -> dict:
    folder = Path(snap["path"]).with_suffix("").parent / "val" / Path(snap["path"]).stem
    if snap["learner"] == "sb3-ppo":
        if not (folder / "trials.csv").exists():
            import torch
            from stable_baselines3 import PPO

            import huauv

            torch.set_num_threads(1)
            model = PPO.load(snap["path"], device="cpu")
            huauv.evaluate(lambda obs: model.predict(obs, deterministic=True)[0], out=folder,
                           trials=args.val_trials, seed=args.val_seed, force=True, name="sb3-ppo", progress=False)
    else:
        evaluate(args.exe, f"dsac:{snap['path']}", args.val_trials, args.val_seed, folder)
    r, hits = ratios(folder, val_bug2)
    return {"learner": snap["learner"], "seed": snap["seed"], "minutes": round(snap["minutes"], 2),
            "env_steps": snap["env_steps"], **{f"ratio_{s}_{d}": round(x, 4) for (s, d), x in zip(CELLS, r)},
            **{f"collisions_{s}_{d}": h for (s, d), h in zip(CELLS, hits)}, "score": round(score(r), 4)}


def train(args) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    procs = []
    for seed in args.seeds:
        if (args.out / f"seed_{seed}" / "snapshots.json").exists():
            continue
        cmd = [sys.executable, __file__, "train-one", "--learner", args.learner, "--seed", str(seed),
               "--minutes", str(args.minutes), "--every-s", str(args.every_s), "--out", str(args.out),
               "--exe", str(args.exe)]
        procs.append((seed, subprocess.Popen(cmd)))
    for seed, proc in procs:
        if proc.wait() != 0:
            sys.exit(f"learner_curves: seed {seed} failed")
    val_bug2 = evaluate(args.exe, "bug2", args.val_trials, args.val_seed, args.out / "val_bug2")
    rows = []
    for seed in args.seeds:
        for snap in json.loads((args.out / f"seed_{seed}" / "snapshots.json").read_text()):
            row = score_snapshot(args, snap, val_bug2)
            rows.append(row)
            cells = " ".join(f"{row['ratio_' + s + '_' + d]:.2f}" for s, d in CELLS)
            print(f"{row['learner']} seed {seed} {row['minutes']:5.1f} min {row['env_steps']:>10} steps: "
                  f"{cells} score {row['score']:.3f}", flush=True)
    write_csv(args.out / "curves.csv", rows)


def plot(args) -> None:
    rows = []
    for run in args.runs:
        with open(run / "curves.csv", newline="") as f:
            rows += list(csv.DictReader(f))
    if args.ppo:
        with open(args.ppo, newline="") as f:
            for r in csv.DictReader(f):
                rows.append({"learner": "ppo (M1)", "seed": r["seed"], "minutes": r["loop_minutes"],
                             "env_steps": r["env_steps"], **{k: v for k, v in r.items() if k.startswith(("ratio_", "collisions_"))},
                             "score": r["score"]})
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(args.out / "learners.csv", rows)
    # The table compares the learners at the same minutes: PPO's runs went on longer.
    within = [r for r in rows if args.within_minutes is None or float(r["minutes"]) <= args.within_minutes + 0.1]
    (args.out / "summary.md").write_text(summary(within))
    print(summary(within))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    learners = list(dict.fromkeys(r["learner"] for r in rows))
    colours = dict(zip(learners, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for learner in learners:
        for k, seed in enumerate(sorted({r["seed"] for r in rows if r["learner"] == learner})):
            mine = [r for r in rows if r["learner"] == learner and r["seed"] == seed]
            label = LABELS.get(learner, learner) if k == 0 else None
            axes[0].plot([float(r["env_steps"]) for r in mine], [float(r["score"]) for r in mine],
                         color=colours[learner], marker="o", markersize=3, label=label)
            axes[1].plot([float(r["minutes"]) for r in mine], [float(r["score"]) for r in mine],
                         color=colours[learner], marker="o", markersize=3)
    for ax, label in zip(axes, ["env steps", "wall-clock minutes (3 seeds side by side, 2 cores)"]):
        ax.axhline(1.0, color="grey", linestyle="--", linewidth=1)
        ax.set_xlabel(label)
        ax.set_yscale("log")
    axes[0].set_xscale("log")
    for axis in (axes[0].yaxis, axes[1].yaxis):
        axis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        axis.set_minor_formatter(matplotlib.ticker.ScalarFormatter())
    axes[0].set_ylabel("validation: geometric mean of the 4 ratios to Bug2")
    axes[0].legend()
    fig.suptitle("Bare, from the reward alone, trained in air (Env 1 + Env 2); below 1 beats Bug2")
    fig.tight_layout()
    fig.savefig(args.out / "learners.png", dpi=100)
    print(f"wrote {args.out / 'learners.png'} and learners.csv")


def summary(rows: list[dict]) -> str:
    """Per learner: its seeds' env steps at their last snapshot, their best and last validation
    scores and the best snapshot's four ratios and collisions (medians over the seeds)."""
    import statistics

    def med(values) -> str:
        values = [float(v) for v in values]
        return f"{statistics.median(values):.2f} [{min(values):.2f}, {max(values):.2f}]"

    names = [f"{s} {d}" for s, d in CELLS]
    lines = ["| learner | seeds | env steps (last snapshot) | minutes | best validation score | last snapshot's score | "
             "best snapshot's ratios, " + " / ".join(names) + " | its collisions (of the validation trials) |",
             "|---|---|---|---|---|---|---|---|"]
    for learner in dict.fromkeys(r["learner"] for r in rows):
        seeds = sorted({r["seed"] for r in rows if r["learner"] == learner})
        per_seed = [[r for r in rows if r["learner"] == learner and r["seed"] == seed] for seed in seeds]
        last = [max(rs, key=lambda r: float(r["minutes"])) for rs in per_seed]
        best = [min(rs, key=lambda r: float(r["score"])) for rs in per_seed]
        ratios_text = " / ".join(f"{statistics.median(float(b[f'ratio_{s}_{d}']) for b in best):.2f}" for s, d in CELLS)
        hits = " / ".join(f"{statistics.median(int(b[f'collisions_{s}_{d}']) for b in best):g}" for s, d in CELLS)
        lines.append(f"| {learner} | {len(seeds)} | {statistics.median(int(float(r['env_steps'])) for r in last):,.0f} | "
                     f"{statistics.median(float(r['minutes']) for r in last):.1f} | {med(b['score'] for b in best)} | "
                     f"{med(r['score'] for r in last)} | {ratios_text} | {hits} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("train", "train-one"):
        t = sub.add_parser(name)
        t.add_argument("--learner", choices=LEARNERS, required=True)
        t.add_argument("--minutes", type=float, default=12.0)
        t.add_argument("--every-s", type=float, default=120.0)
        t.add_argument("--val-trials", type=int, default=20)
        t.add_argument("--val-seed", type=int, default=1_000_000)
        t.add_argument("--exe", type=Path, default=EXE)
        t.add_argument("--out", type=Path, required=True)
        if name == "train":
            t.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
        else:
            t.add_argument("--seed", type=int, required=True)
    q = sub.add_parser("plot")
    q.add_argument("--runs", type=Path, nargs="+", required=True)
    q.add_argument("--ppo", type=Path, help="a benches/ppo_recipe.py curves.csv")
    q.add_argument("--within-minutes", type=float, help="the table's snapshots: those within these minutes")
    q.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    if args.command != "plot" and not args.exe.exists():
        sys.exit(f"learner_curves: no binary at {args.exe} (build it, or give --exe)")
    {"train": train, "train-one": train_one, "plot": plot}[args.command](args)


if __name__ == "__main__":
    main()
