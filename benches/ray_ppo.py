"""PPO's environment steps per second: `huauv train --algo ppo` in one process beside PPO's
collectors as Ray actors (lock-step and async) on a local two-node cluster on 127.0.0.1, one
CPU per node.

    python benches/ray_ppo.py --collectors 2 --iterations 8 --csv docs/data/bench/ray/ray_ppo.csv

Each configuration trains a fresh run of PPO's default settings (Env 1 air, `--envs` envs,
64-step rollouts) for `--iterations` iterations; the rate is the env steps of every iteration
after the first (the warm-up: actors starting, first allocations) over their wall time. For
`huauv train` that wall time is the sum of its iterations' logged phases. Written as CSV and a
Markdown table on stdout.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray
from ray.cluster_utils import Cluster

from huauv.train import PpoRayTrainer


def cli_rate(envs: int, iterations: int, out: Path) -> float:
    """`huauv train --algo ppo`'s env steps/s over its iterations after the first."""
    exe = Path(os.environ.get("CARGO_TARGET_DIR", Path(__file__).resolve().parents[1] / "target")) / "release" / "huauv"
    per = envs * 64
    subprocess.run([str(exe), "train", "--algo", "ppo", "--envs", str(envs), "--env-steps", str(per * iterations),
                    "--out", str(out)], check=True, capture_output=True)
    lines = (out / "iterations.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in lines[2:]]
    seconds = sum(float(r["env_s"]) + float(r["inference_s"]) + float(r["update_s"]) for r in rows)
    return per * len(rows) / seconds


def ray_rate(mode: str, collectors: int, envs: int, iterations: int, out: Path) -> tuple[float, int]:
    """The Ray trainer's env steps/s over its iterations after the first, and its stale rollouts."""
    marks: dict = {}

    def on_iteration(t: PpoRayTrainer) -> None:
        if "t0" not in marks:
            marks.update(t0=time.perf_counter(), steps0=t.state["env_steps"])

    t = PpoRayTrainer(dict(out=str(out), envs=envs, env_steps=envs * 64 * iterations), mode=mode,
                      collectors=collectors, worker_cpus=0.5, learner_cpus=0.5)
    t.run(on_iteration=on_iteration)
    dt = time.perf_counter() - marks["t0"]
    return (t.state["env_steps"] - marks["steps0"]) / dt, t.state["stale_rollouts"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--collectors", type=int, default=2)
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--iterations", type=int, default=8)
    p.add_argument("--csv", type=Path)
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows.append(dict(trainer="`huauv train --algo ppo` (one process)", collectors=1,
                         env_steps_per_s=cli_rate(args.envs, args.iterations, tmp / "cli"), stale_rollouts=0))
        c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
        c.add_node(num_cpus=1)
        ray.init(address=c.address, include_dashboard=False, log_to_driver=False)
        try:
            for mode in ("lockstep", "async"):
                rate, stale = ray_rate(mode, args.collectors, args.envs, args.iterations, tmp / mode)
                rows.append(dict(trainer=f"Ray, {mode}", collectors=args.collectors, env_steps_per_s=rate,
                                 stale_rollouts=stale))
        finally:
            ray.shutdown()
            c.shutdown()
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            for r in rows:
                w.writerow(dict(r, env_steps_per_s=f"{r['env_steps_per_s']:.0f}"))
    print("| trainer | collectors | env steps/s | stale rollouts |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['trainer']} | {r['collectors']} | {r['env_steps_per_s']:,.0f} | {r['stale_rollouts']} |")


if __name__ == "__main__":
    main()
