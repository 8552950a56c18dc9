"""The README's two crossing figures: a crossing of the water surface in the chase view, and the
height through the episode (Bug2 in the 3-D task, `crossing3d`, from the water start).

    python3 scripts/crossing_figures.py [--seed 1] [--steps 1500] [--out docs/figures]

Writes `crossing_chase.png` (the chase frame at the first crossing from water into air, beside
the frame 3 s after it) and `crossing_height.png` (the height, the surface and the pursued
target's height against time). Needs the package (`pip install ./python`), a wgpu adapter for
the frames (lavapipe will do) and matplotlib.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import huauv  # noqa: E402

WALL_M = 3.5  # crossing3d's wall height: the block's height is over it
LEVEL_M = 1.5  # its water level
COMMON_MAX_M = 10.0  # the observation's range scale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = ap.parse_args()

    env = huauv.MonitoringEnv("crossing3d", "water", render_mode="rgb_array", camera="chase")
    policy = huauv.Policy("bug2", scene="crossing3d")
    policy.reset(args.seed)
    obs, _ = env.reset(seed=args.seed)
    n_targets = 3
    dt_s = 1.0 / float(env.unwrapped._env.task_settings()["control_hz"])
    times, heights, pursued_heights = [], [], []
    frames, crossed_at = [], None
    for k in range(args.steps):
        block = obs[-(4 + n_targets) :]
        height = block[0] * WALL_M
        flags = [obs[6 + 7 * i + 4] for i in range(n_targets)]
        pursued = int(np.argmax(flags))
        times.append(k * dt_s)
        heights.append(height)
        pursued_heights.append(height + block[4 + pursued] * COMMON_MAX_M)
        action = policy.act(obs[None, :])[0]
        obs, _, terminated, truncated, _ = env.step(action)
        medium = obs[-(4 + n_targets) + 3]
        if crossed_at is None and block[3] == 1.0 and medium == 0.0:
            crossed_at = k
            frames.append(env.render())
        if crossed_at is not None and k == crossed_at + 30:
            frames.append(env.render())
        if terminated or truncated:
            break
    args.out.mkdir(parents=True, exist_ok=True)

    if len(frames) == 2:
        plt.imsave(args.out / "crossing_chase.png", np.concatenate(frames, axis=1))
        print(f"surfacing at {crossed_at * dt_s:.1f} s: {args.out / 'crossing_chase.png'}")
    else:
        print("no crossing from water into air in this episode: try another --seed")

    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.axhspan(0, LEVEL_M, color="#1f77b4", alpha=0.12, label="water")
    ax.axhline(LEVEL_M, color="#1f77b4", lw=1)
    ax.plot(times, pursued_heights, color="#888888", lw=1, ls="--", label="pursued target's height")
    ax.plot(times, heights, color="#6a1fd0", lw=1.8, label="vehicle's height")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("height above the floor (m)")
    ax.set_ylim(0, WALL_M)
    ax.set_xlim(0, times[-1])
    ax.set_title(f"Bug2 in the 3-D crossing task (crossing3d, water start, seed {args.seed})")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "crossing_height.png", dpi=100)
    print(f"height through the episode: {args.out / 'crossing_height.png'}")


if __name__ == "__main__":
    main()
