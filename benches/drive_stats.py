"""How a policy drives: forward speed and commands by where the pursued target lies and how near
the nearest return is, over a few episodes from Python (no guard unless the policy is
`guarded:...`).

    python benches/drive_stats.py --scene env2 --domain air --episodes 3 \
        pursuit dsac:runs/distill_fast/seed_0/rounds/12

For each policy: the mean forward speed (over v_max), the share of steps below 0.3 of it, the
visits per episode, the mean sigma, and the mean forward command (-1 stop, +1 full speed) with
the target ahead, off the bow and behind, and with the target ahead by the nearest range sector
(normalised by the sensor's range). A student that averages its teacher's stop-and-turn with its
drive-on shows here as a slow forward command with the target dead ahead.
"""
from __future__ import annotations

import argparse

import numpy as np

import huauv

# The observation's layout (`Observation::LAYOUT` in src/task.rs): the vehicle's block, each
# target's block (range, cos and sin of the bearing, sigma, pursued, velocity), then the sectors.
VEHICLE_LEN, TARGET_LEN, TARGETS = 6, 7, 3
SECTORS_FROM = VEHICLE_LEN + TARGET_LEN * TARGETS


def pursued_bearing_rad(obs: np.ndarray) -> float:
    for k in range(TARGETS):
        block = obs[VEHICLE_LEN + TARGET_LEN * k: VEHICLE_LEN + TARGET_LEN * (k + 1)]
        if block[4] > 0.5:
            return abs(float(np.arctan2(block[2], block[1])))
    return float("nan")


def drive(name: str, scene: str, domain: str, episodes: int, steps: int, seed: int) -> dict[str, float]:
    env = huauv.MonitoringEnv(scene=scene, domain=domain)
    policy = huauv.policy(name, scene=scene)
    rows, visits, sigmas = [], 0, []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        policy.reset(seed + episode)
        info: dict = {}
        for _ in range(steps):
            action = policy.act(obs[None].astype(np.float32))[0]
            rows.append((action[0], pursued_bearing_rad(obs), obs[SECTORS_FROM:].min(), obs[4]))
            obs, _, terminated, truncated, info = env.step(action)
            sigmas.append(float(np.mean(info["sigma"])))
            if terminated or truncated:
                break
        visits += int(np.sum(info["visit_count"]))
    r = np.array(rows)
    command, bearing, nearest, speed = r.T

    def mean_where(mask: np.ndarray) -> float:
        return float(command[mask].mean()) if mask.any() else float("nan")

    ahead = bearing < 0.3
    return {
        "speed": float(speed.mean()),
        "slow_share": float((speed < 0.3).mean()),
        "visits_per_episode": visits / episodes,
        "mean_sigma": float(np.mean(sigmas)),
        "cmd_ahead": mean_where(ahead),
        "cmd_off_bow": mean_where((bearing >= 0.3) & (bearing < 1.6)),
        "cmd_behind": mean_where(bearing >= 1.6),
        "cmd_ahead_near_0.1": mean_where(ahead & (nearest < 0.1)),
        "cmd_ahead_near_0.2": mean_where(ahead & (nearest >= 0.1) & (nearest < 0.2)),
        "cmd_ahead_clear": mean_where(ahead & (nearest >= 0.2)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="+")
    p.add_argument("--scene", default="env2")
    p.add_argument("--domain", default="air")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=2000)
    args = p.parse_args()
    stats = {name: drive(name, args.scene, args.domain, args.episodes, args.steps, args.seed) for name in args.policies}
    keys = list(next(iter(stats.values())))
    print("| policy | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for name, s in stats.items():
        print(f"| {name} | " + " | ".join(f"{s[k]:.2f}" for k in keys) + " |")


if __name__ == "__main__":
    main()
