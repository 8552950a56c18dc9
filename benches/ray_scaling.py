"""Training throughput against the number of workers: `huauv train` (threads in one process)
beside the Ray trainer (actors on a local two-node cluster on 127.0.0.1, one CPU per node),
in lock-step and asynchronous modes, and the same without updates, which shows where the
learner becomes the bound.

    python benches/ray_scaling.py --workers 1 2 4 --seconds 60 --csv docs/data/bench/ray/ray_scaling.csv

Each configuration trains a fresh Env 1 air run (the default network and recipe, unguarded)
for about `--seconds` of wall time after a warm-up, and reports environment steps and updates
per second over that time. Written as CSV and a Markdown table on stdout.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray
from ray.cluster_utils import Cluster

from huauv import _huauv
from huauv.train import RayTrainer


def timed_run(trainer: RayTrainer, seconds: float, learning: bool = True) -> tuple[float, float]:
    """Env steps/s and updates/s of `trainer` over `seconds`, from the end of its warm-up (and,
    when `learning`, its first updates)."""
    marks: dict = {}

    def on_round(t: RayTrainer) -> None:
        s = t.state
        if "t0" not in marks and not s["random"] and (s["updates"] > 0 or not learning):
            marks.update(t0=time.perf_counter(), steps0=s["env_steps"], updates0=s["updates"])
        if "t0" in marks and time.perf_counter() - marks["t0"] >= seconds:
            marks.update(t1=time.perf_counter(), steps1=s["env_steps"], updates1=s["updates"])
            raise StopIteration

    try:
        trainer.run(on_round=on_round)
    except StopIteration:
        pass
    dt = marks["t1"] - marks["t0"]
    return (marks["steps1"] - marks["steps0"]) / dt, (marks["updates1"] - marks["updates0"]) / dt


def cli_run(settings: dict, seconds: float) -> tuple[float, float]:
    """`huauv train` itself, for `seconds` after the warm-up, from its logs."""
    import subprocess

    exe = Path(os.environ.get("CARGO_TARGET_DIR", Path(__file__).resolve().parents[1] / "target")) / "release" / "huauv"
    out = Path(settings["out"])
    flags = [a for k, v in settings.items() if k != "out" for a in (f"--{k.replace('_', '-')}", str(v))]
    proc = subprocess.Popen([str(exe), "train", "--out", str(out), "--unguarded", *flags],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "updates.csv"

    def last() -> tuple[int, int]:
        rows = log.read_text().splitlines()[1:] if log.exists() else []
        return (int(rows[-1].split(",")[0]), int(rows[-1].split(",")[1])) if rows else (0, 0)

    while last()[0] < 200:
        time.sleep(0.2)
    (u0, s0), t0 = last(), time.perf_counter()
    time.sleep(seconds)
    (u1, s1), t1 = last(), time.perf_counter()
    proc.terminate()
    proc.wait()
    return (s1 - s0) / (t1 - t0), (u1 - u0) / (t1 - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--csv", type=Path)
    args = p.parse_args()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="ray_scaling_"))
    try:
        for k in args.workers:
            base = dict(workers=k, episodes=1_000_000, warmup_steps=2000, checkpoint_every=10_000_000, seed=0)
            sps, ups = cli_run(dict(base, out=str(tmp / f"cli_{k}")), args.seconds)
            rows.append(("huauv train (threads)", k, "0.5", sps, ups))
            for mode in ("lockstep", "async"):
                for upd in ("0.5", "0"):
                    settings = dict(base, out=str(tmp / f"{mode}_{k}_{upd}"), guarded=False,
                                    updates_per_step=float(upd))
                    _huauv.check_train(**settings)
                    t = RayTrainer(settings, mode=mode, worker_cpus=min(1.0, 1.0 / k), learner_cpus=0.5)
                    sps, ups = timed_run(t, args.seconds, learning=upd != "0")
                    rows.append((f"ray {mode}", k, upd, sps, ups))
                    print(rows[-1], flush=True)
    finally:
        ray.shutdown()
        cluster.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    print("\n| trainer | workers | updates per step | env steps/s | updates/s |\n|---|---|---|---|---|")
    for name, k, upd, sps, ups in rows:
        print(f"| {name} | {k} | {upd} | {sps:,.0f} | {ups:,.0f} |")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["trainer", "workers", "updates_per_step", "env_steps_per_s", "updates_per_s"])
            w.writerows([(n, k, u, f"{s:.1f}", f"{x:.1f}") for n, k, u, s, x in rows])


if __name__ == "__main__":
    main()
