"""Environment steps per second per core: Rust (`huauv bench env`, and `huauv bench vector`, the
engine under the native vector env, on one thread and on every core), the single Gymnasium env
from Python, Gymnasium's SyncVectorEnv over it, and the native vector env at 1, 16, 64 and 256
envs.

    pip install ./python && cargo build --release
    python benches/python_env.py [--scene env2 --domain air --rounds 10 --seconds 0.5 --csv results.csv]

Actions are drawn beforehand (uniform in [-1, 1]), so the figures are the environment's cost.
"Per core" divides by the threads a configuration uses (the native env is also run with one
thread, the fair comparison with the single-threaded Rust figure).

The machine's speed drifts (a shared VM here, by up to a third within seconds), so every
configuration is measured between two runs of the Rust reference, `huauv bench env`'s own
function (`huauv._huauv.bench_env`, the library function the CLI calls, run in this process
with the GIL released), and its ratio is taken to the mean of the two; the table gives the
median over rounds and the ratio's range. Each round also runs the CLI itself in its own
process between two in-process references (the first row: it should read 100 %), and the
all-core configurations are also set against the Rust figure per core with every core busy
(one reference per core, side by side, measured just before them): on a small VM one process
alone may run faster than each of several, so that is the ceiling of any all-core
configuration."""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import huauv

REPO = Path(__file__).resolve().parents[1]


def huauv_exe() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "huauv"


def rust_steps_per_s(scene: str, domain: str, steps: int) -> float:
    out = subprocess.run(
        [str(huauv_exe()), "bench", "env", "--scene", scene, "--domain", domain, "--policy", "random", "--steps", str(steps)],
        capture_output=True, text=True, check=True,
    ).stdout
    m = re.search(r"env steps/s\s+([\d,._]+)", out)
    if not m:
        raise RuntimeError(f"could not read steps/s from:\n{out}")
    return float(m.group(1).replace(",", "").replace("_", ""))


def timed(step, seconds: float) -> float:
    """Steps per second of `step()` (which returns how many env steps it took)."""
    for _ in range(3):
        step()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += step()
    return n / (time.perf_counter() - t0)


def reference_steps_per_s(scene: str, domain: str, seconds: float, guess: float) -> float:
    """`huauv bench env`'s figure, in this process, over about `seconds`."""
    return huauv._huauv.bench_env(scene, domain, max(2000, int(guess * seconds)), "random")


def every_core_reference(scene: str, domain: str, seconds: float, guess: float, cores: int) -> float:
    """The Rust figure per core with every core busy: one reference per core, side by side (each
    releases the GIL), their rates averaged."""
    rates = [0.0] * cores

    def one(i: int) -> None:
        rates[i] = reference_steps_per_s(scene, domain, seconds, guess)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(cores)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(rates) / cores


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="env2")
    p.add_argument("--domain", default="air")
    p.add_argument("--seconds", type=float, default=0.5, help="per configuration and round")
    p.add_argument("--reference-seconds", type=float, default=0.3, help="per reference run")
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--csv", type=Path)
    args = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    rng = np.random.default_rng(0)
    k = [0]
    scene, domain, secs = args.scene, args.domain, args.seconds

    # Every configuration, built once: (name, envs, threads used, measure) with `measure()`
    # returning env steps per second over about `secs`.
    configs = []

    def cli_env() -> float:
        return rust_steps_per_s(scene, domain, max(2000, int(guess[0] * secs)))

    guess = [reference_steps_per_s(scene, domain, 0.2, 10000)]
    configs.append(("rust: huauv bench env, the CLI in its own process", 1, 1, cli_env))

    def rust_vector(n: int, threads: int):
        return lambda: huauv._huauv.bench_vector(scene, domain, n, threads, secs)

    for n in (1, 16, 64, 256):
        configs.append((f"rust: huauv bench vector x {n}", n, 1, rust_vector(n, 1)))

    env = huauv.MonitoringEnv(scene, domain)
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, (4096, 2)).astype(np.float32)

    def single():
        _, _, term, trunc, _ = env.step(actions[k[0] % 4096])
        k[0] += 1
        if term or trunc:
            env.reset()
        return 1

    configs.append(("python: MonitoringEnv.step", 1, 1, lambda: timed(single, secs)))

    n_sync = 16
    sync = gym.vector.SyncVectorEnv([lambda: huauv.MonitoringEnv(scene, domain) for _ in range(n_sync)])
    sync.reset(seed=0)
    sync_batch = rng.uniform(-1, 1, (64, n_sync, 2)).astype(np.float32)

    def sync_step():
        sync.step(sync_batch[k[0] % 64])
        k[0] += 1
        return n_sync

    configs.append((f"python: SyncVectorEnv x {n_sync}", n_sync, 1, lambda: timed(sync_step, secs)))

    def python_vector(n: int, threads: int):
        venv = huauv.VectorMonitoringEnv(num_envs=n, scene=scene, domain=domain, threads=threads)
        venv.reset(seed=0)
        used = min(venv.threads, max(1, -(-n // 4)))
        batch = rng.uniform(-1, 1, (16, n, 2)).astype(np.float32)

        def vec_step():
            venv.step(batch[k[0] % 16])
            k[0] += 1
            return n

        return (f"python: native vector env x {n}" + (" (all cores)" if used > 1 else ""), n, used,
                lambda: timed(vec_step, secs))

    for n in (1, 16, 64, 256):
        configs.append(python_vector(n, 1))
    first_all_core = len(configs)
    for n in (16, 64, 256):
        configs.append(python_vector(n, 0))
        # The engine itself on every core, from Rust, right beside it: what the threads cost
        # without Python.
        configs.append((f"rust: huauv bench vector x {n} (all cores)", n, cores, rust_vector(n, 0)))

    names = [c[0] for c in configs]
    shape = [(c[1], c[2]) for c in configs]
    sps = np.zeros((args.rounds, len(configs)))
    refs = np.zeros((args.rounds, len(configs)))
    busy = np.zeros(args.rounds)
    for r in range(args.rounds):
        before = reference_steps_per_s(scene, domain, args.reference_seconds, guess[0])
        for i, (_, _, _, measure) in enumerate(configs):
            if i == first_all_core:
                busy[r] = every_core_reference(scene, domain, args.reference_seconds, guess[0], cores)
            sps[r, i] = measure()
            after = reference_steps_per_s(scene, domain, args.reference_seconds, guess[0])
            refs[r, i] = 0.5 * (before + after)
            before = guess[0] = after
        print(f"round {r + 1}/{args.rounds}: huauv bench env {np.median(refs[r]):,.0f} steps/s alone (median), "
              f"{busy[r]:,.0f} per core with every core busy", file=sys.stderr)
    sync.close()

    median = np.median(sps, axis=0)
    per_core = sps / np.array([t for _, t in shape])
    ratio = per_core / refs
    ratio_median = np.median(ratio, axis=0)
    ratio_lo, ratio_hi = ratio.min(axis=0), ratio.max(axis=0)
    ratio_busy = per_core / busy[:, None]
    busy_median, busy_lo, busy_hi = np.median(ratio_busy, axis=0), ratio_busy.min(axis=0), ratio_busy.max(axis=0)
    busy_share = busy / refs[:, first_all_core]

    print(f"{scene} {domain}, {cores} cores ({sys.platform}), huauv {huauv.__version__}, {args.rounds} rounds of "
          f"{secs} s per configuration, each between two {args.reference_seconds} s references; medians, and the "
          f"ratio's range over rounds\n")
    print(f"Rust reference (`huauv bench env`): {np.median(refs):,.0f} steps/s alone; per core with every core busy "
          f"({cores} side by side): {np.median(busy):,.0f} steps/s, {np.median(busy_share):.0%} of one alone (median)\n")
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
                        "rust_reference", "ratio_to_rust_per_core", "rust_per_core_every_core_busy",
                        "ratio_to_rust_every_core_busy"])
            for r in range(args.rounds):
                for i, (name, (n, threads)) in enumerate(zip(names, shape)):
                    w.writerow([name, n, threads, r, f"{sps[r, i]:.1f}", f"{per_core[r, i]:.1f}",
                                f"{refs[r, i]:.1f}", f"{ratio[r, i]:.4f}", f"{busy[r]:.1f}",
                                f"{ratio_busy[r, i]:.4f}"])


if __name__ == "__main__":
    main()
