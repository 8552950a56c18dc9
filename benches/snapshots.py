"""Snapshots of a learner while it trains, every so many seconds of wall clock, for learning
curves against minutes (benches/sb3_vs_dsac.py, benches/learner_curves.py): SB3's own `save`
from a callback, or `huauv export-policy` of the latest checkpoint of a `huauv train` run."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path


def sb3_callback(out: Path, minutes: float, every_s: float, learner: str, seed: int, snaps: list[dict]):
    """A Stable-Baselines3 callback that saves the model into `out` every `every_s` seconds and at
    the end of `minutes`, appending a record to `snaps`, and stops training at `minutes`."""
    from stable_baselines3.common.callbacks import BaseCallback

    start = time.time()

    class Snapshots(BaseCallback):
        last = start

        def _on_step(self) -> bool:
            now = time.time()
            if now - self.last >= every_s or now - start >= minutes * 60:
                self.last = now
                path = out / f"snap_{len(snaps):03d}.zip"
                self.model.save(path)
                snaps.append({"learner": learner, "seed": seed, "path": str(path), "minutes": (now - start) / 60,
                              "env_steps": self.num_timesteps, "updates": self.model._n_updates})
                print(f"{learner} seed {seed}: snapshot {len(snaps)} at {snaps[-1]['minutes']:.1f} min, "
                      f"{self.num_timesteps} steps", flush=True)
            return now - start < minutes * 60

    return Snapshots()


def export_while_training(exe: Path, cmd: list[str], run: Path, out: Path, minutes: float, every_s: float,
                          learner: str, seed: int) -> list[dict]:
    """Runs `cmd` (a `huauv train` writing `run`) for `minutes`, exporting its latest checkpoint
    into `out/snap_NNN` every `every_s` seconds (a checkpoint not newer than the last is skipped;
    one caught mid-write is retried at the next)."""
    if run.exists():
        shutil.rmtree(run)
    log = open(out / "train.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=log)
    snaps: list[dict] = []
    start = time.time()
    seen = None
    try:
        while time.time() - start < minutes * 60:
            time.sleep(min(every_s, max(1.0, minutes * 60 - (time.time() - start))))
            if proc.poll() is not None:
                sys.exit(f"{learner} seed {seed} stopped; see {out / 'train.log'}")
            state = run / "checkpoint" / "state.json"
            try:
                progress = json.loads(state.read_text()).get("progress", {})
            except (FileNotFoundError, json.JSONDecodeError):
                continue
            if progress.get("env_steps") == seen:
                continue
            snap = out / f"snap_{len(snaps):03d}"
            if snap.exists():
                shutil.rmtree(snap)
            done = subprocess.run([str(exe), "export-policy", str(run), str(snap)], capture_output=True, text=True)
            if done.returncode != 0:
                print("export failed (retried at the next snapshot):", done.stderr.strip(), flush=True)
                continue
            seen = progress.get("env_steps")
            snaps.append({"learner": learner, "seed": seed, "path": str(snap), "minutes": (time.time() - start) / 60,
                          "env_steps": seen, "updates": progress.get("updates")})
            print(f"{learner} seed {seed}: snapshot {len(snaps)} at {snaps[-1]['minutes']:.1f} min, {seen} env steps",
                  flush=True)
    finally:
        proc.terminate()
        proc.wait()
    return snaps
