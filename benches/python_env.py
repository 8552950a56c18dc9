"""Environment steps per second per core: Rust (`huauv bench env`, and `huauv bench vector`, the
engine under the native vector env, on one thread and on every core), the single Gymnasium env
from Python, Gymnasium's SyncVectorEnv over it, and the native vector env at 1, 16, 64 and 256
envs.

    pip install ./python && cargo build --release
    python benches/python_env.py [--scene env2 --domain air --rounds 5 --seconds 0.8 --csv results.csv]

Actions are drawn beforehand (uniform in [-1, 1]), so the figures are the environment's cost.
"Per core" divides by the threads a configuration uses (the native env is also run with one
thread, the fair comparison with the single-threaded Rust figure). The machine's speed drifts
(a shared VM here, by up to a third within a minute), so the figures come in rounds: each round
runs `huauv bench env` and then every configuration, each ratio is taken within its round, and
the table gives the median over rounds and the ratio's range. The all-core configurations are
also set against the Rust figure per core with every core busy (one `huauv bench env` per
core, side by side, measured just before them): on a small VM one process alone runs faster
than each of several, so that is the ceiling of any all-core configuration."""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import huauv

REPO = Path(__file__).resolve().parents[1]


def huauv_exe() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "huauv"


def rust_vector_steps_per_s(scene: str, domain: str, envs: list[int], seconds: float,
                            threads: int = 1) -> dict[int, float]:
    out = subprocess.run(
        [str(huauv_exe()), "bench", "vector", "--scene", scene, "--domain", domain, "--threads", str(threads),
         "--envs", ",".join(map(str, envs)), "--seconds", str(seconds)],
        capture_output=True, text=True, check=True,
    ).stdout
    rows = {}
    for line in out.splitlines():
        cols = line.split()
        if len(cols) == 4 and cols[0].isdigit():
            rows[int(cols[0])] = float(cols[2])
    if len(rows) != len(envs):
        raise RuntimeError(f"could not read `huauv bench vector` from:\n{out}")
    return rows


def rust_steps_per_s(scene: str, domain: str, steps: int) -> float:
    out = subprocess.run(
        [str(huauv_exe()), "bench", "env", "--scene", scene, "--domain", domain, "--policy", "random", "--steps", str(steps)],
        capture_output=True, text=True, check=True,
    ).stdout
    m = re.search(r"env steps/s\s+([\d,._]+)", out)
    if not m:
        raise RuntimeError(f"could not read steps/s from:\n{out}")
    return float(m.group(1).replace(",", "").replace("_", ""))


def rust_steps_per_s_every_core(scene: str, domain: str, steps: int, cores: int) -> float:
    """The Rust figure per core with every core busy: one `huauv bench env` per core, pinned and
    side by side, their rates averaged. On a small VM one process alone runs faster than each
    of several (shared caches, the host's scheduling), so this, not the lone figure, is what a
    configuration on all cores can reach."""
    cmd = [str(huauv_exe()), "bench", "env", "--scene", scene, "--domain", domain, "--policy", "random",
           "--steps", str(steps)]
    procs = [subprocess.Popen(["taskset", "-c", str(c), *cmd], stdout=subprocess.PIPE, text=True)
             for c in sorted(os.sched_getaffinity(0))[:cores]]
    rates = []
    for proc in procs:
        out = proc.communicate()[0]
        m = re.search(r"env steps/s\s+([\d,._]+)", out)
        if proc.returncode != 0 or not m:
            raise RuntimeError(f"could not read steps/s from:\n{out}")
        rates.append(float(m.group(1).replace(",", "").replace("_", "")))
    return sum(rates) / len(rates)


def timed(step, seconds: float) -> float:
    """Steps per second of `step()` (which returns how many env steps it took)."""
    for _ in range(3):
        step()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += step()
    return n / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="env2")
    p.add_argument("--domain", default="air")
    p.add_argument("--seconds", type=float, default=0.8, help="per configuration and round")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--csv", type=Path)
    args = p.parse_args()
    cores = os.cpu_count() or 1
    rng = np.random.default_rng(0)
    k = [0]

    # Every configuration, built once; each is a (name, envs, threads, step) with `step()`
    # returning how many env steps it took.
    configs = []
    env = huauv.MonitoringEnv(args.scene, args.domain)
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, (4096, 2)).astype(np.float32)

    def single():
        _, _, term, trunc, _ = env.step(actions[k[0] % 4096])
        k[0] += 1
        if term or trunc:
            env.reset()
        return 1

    configs.append(("python: MonitoringEnv.step", 1, 1, single))

    n_sync = 16
    sync = gym.vector.SyncVectorEnv([lambda: huauv.MonitoringEnv(args.scene, args.domain) for _ in range(n_sync)])
    sync.reset(seed=0)
    sync_batch = rng.uniform(-1, 1, (64, n_sync, 2)).astype(np.float32)

    def sync_step():
        sync.step(sync_batch[k[0] % 64])
        k[0] += 1
        return n_sync

    configs.append((f"python: SyncVectorEnv x {n_sync}", n_sync, 1, sync_step))

    def vector_config(n: int, threads: int):
        venv = huauv.VectorMonitoringEnv(num_envs=n, scene=args.scene, domain=args.domain, threads=threads)
        venv.reset(seed=0)
        used = venv.threads if threads == 0 else 1
        used = min(used, max(1, -(-n // 4)))
        batch = rng.uniform(-1, 1, (16, n, 2)).astype(np.float32)

        def vec_step():
            venv.step(batch[k[0] % 16])
            k[0] += 1
            return n

        return (f"python: native vector env x {n}", n, used, vec_step)

    for threads in (1, 0):
        for n in (1, 16, 64, 256):
            configs.append(vector_config(n, threads))

    vector_sizes = [1, 16, 64, 256]
    all_core_sizes = [16, 64, 256]
    names = ["rust: huauv bench env"] + [f"rust: huauv bench vector x {n}" for n in vector_sizes]
    names += [c[0] + (" (all cores)" if c[2] > 1 else "") for c in configs]
    shape = [(1, 1)] + [(n, 1) for n in vector_sizes] + [(c[1], c[2]) for c in configs]
    # The machine's speed drifts between seconds: every round measures every configuration
    # and the Rust reference, and each ratio is taken within its round.
    per_round, busy_round = [], []
    steps = max(5000, int(25000 * args.seconds))
    for r in range(args.rounds):
        reference = rust_steps_per_s(args.scene, args.domain, steps)
        row = [reference]
        row += list(rust_vector_steps_per_s(args.scene, args.domain, vector_sizes, args.seconds).values())
        row += [timed(c[3], args.seconds) for c in configs if c[2] == 1]
        # The all-core configurations last, right after their own reference, as the drift
        # between seconds is large here.
        busy = rust_steps_per_s_every_core(args.scene, args.domain, steps, max(c[2] for c in configs))
        row += [timed(c[3], args.seconds) for c in configs if c[2] > 1]
        # The engine under the native vector env on every core, from Rust: what the threads
        # cost without Python.
        row += list(rust_vector_steps_per_s(args.scene, args.domain, all_core_sizes, args.seconds, cores).values())
        per_round.append(row)
        busy_round.append(busy)
        print(f"round {r + 1}/{args.rounds}: huauv bench env {reference:,.0f} steps/s alone, "
              f"{busy:,.0f} per core with every core busy", file=sys.stderr)
    sync.close()
    # Columns in the order measured: the single-thread configurations, then the all-core ones.
    order = [0] + list(range(1, 1 + len(vector_sizes)))
    order += [1 + len(vector_sizes) + i for i, c in enumerate(configs) if c[2] == 1]
    order += [1 + len(vector_sizes) + i for i, c in enumerate(configs) if c[2] > 1]
    names = [names[i] for i in order] + [f"rust: huauv bench vector x {n} (all cores)" for n in all_core_sizes]
    shape = [shape[i] for i in order] + [(n, cores) for n in all_core_sizes]
    sps = np.array(per_round)  # rounds x configurations
    median = np.median(sps, axis=0)
    per_core = sps / np.array([t for _, t in shape])
    ratio = per_core / sps[:, :1]
    ratio_median = np.median(ratio, axis=0)
    ratio_lo, ratio_hi = ratio.min(axis=0), ratio.max(axis=0)
    busy = np.array(busy_round)[:, None]
    ratio_busy = per_core / busy
    busy_median, busy_lo, busy_hi = np.median(ratio_busy, axis=0), ratio_busy.min(axis=0), ratio_busy.max(axis=0)

    print(f"{args.scene} {args.domain}, {cores} cores ({sys.platform}), huauv {huauv.__version__}, "
          f"{args.rounds} rounds of {args.seconds} s per configuration; medians, and the ratio's range over rounds\n")
    print(f"Rust per core with every core busy ({cores} `huauv bench env` side by side): "
          f"{np.median(busy):,.0f} steps/s, {np.median(busy[:, 0] / sps[:, 0]):.0%} of one alone (median)\n")
    print("| configuration | envs | threads | steps/s | steps/s per core | vs Rust per core | range "
          "| vs Rust per core, every core busy | range |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (name, (n, threads)) in enumerate(zip(names, shape)):
        busy_cols = f"{busy_median[i]:.0%} | {busy_lo[i]:.0%}-{busy_hi[i]:.0%}" if threads > 1 else " | "
        print(f"| {name} | {n} | {threads} | {median[i]:,.0f} | {median[i] / threads:,.0f} | "
              f"{ratio_median[i]:.0%} | {ratio_lo[i]:.0%}-{ratio_hi[i]:.0%} | {busy_cols} |")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["configuration", "envs", "threads", "round", "steps_per_s", "steps_per_s_per_core",
                        "ratio_to_rust_per_core", "rust_per_core_every_core_busy", "ratio_to_rust_every_core_busy"])
            for r in range(args.rounds):
                for i, (name, (n, threads)) in enumerate(zip(names, shape)):
                    w.writerow([name, n, threads, r, f"{sps[r, i]:.1f}", f"{per_core[r, i]:.1f}",
                                f"{ratio[r, i]:.4f}", f"{busy[r, 0]:.1f}", f"{ratio_busy[r, i]:.4f}"])


if __name__ == "__main__":
    main()
