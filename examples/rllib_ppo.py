"""PPO from RLlib (its new API stack) on huauv's native vector env, scored against Bug2.

    pip install ./python "ray[rllib]" torch
    python examples/rllib_ppo.py --iterations 50 --num-env-runners 2 --num-envs-per-env-runner 16

Each of RLlib's env runners builds its environments with ``gymnasium.make_vec`` through
huauv's ``vector_entry_point`` (``gym_env_vectorize_mode="vector_entry_point"``): one Rust call
steps all of a runner's envs, with no Python per environment. The env id ``huauv:huauv/...``
makes every runner process import huauv, which registers the ids. At the end the deterministic
policy (the mean of the action distribution) is scored with ``huauv.evaluate`` on the paper's
cells, paired with Bug2 on the same seeds. Pass ``--address`` to use a running Ray cluster.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import huauv


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="huauv/Env1-Air-v0")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--num-env-runners", type=int, default=2)
    p.add_argument("--num-envs-per-env-runner", type=int, default=16)
    p.add_argument("--episode-steps", type=int, default=1000, help="training episode length (control steps)")
    p.add_argument("--train-batch-size", type=int, default=4000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--horizon", type=int, default=5000)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--address", default=None, help="a running Ray cluster (default: start one here)")
    p.add_argument("--out", type=Path, default=Path("runs/rllib_ppo"))
    args = p.parse_args()

    # Loopback only when Ray starts its own cluster here.
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.columns import Columns

    torch.set_num_threads(1)
    ray.init(address=args.address, include_dashboard=False, log_to_driver=False)
    config = (
        PPOConfig()
        .environment(f"huauv:{args.env}", env_config={"horizon_steps": args.episode_steps})
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=args.num_envs_per_env_runner,
            gym_env_vectorize_mode="vector_entry_point",
            num_cpus_per_env_runner=0.5,
        )
        .training(train_batch_size_per_learner=args.train_batch_size, minibatch_size=min(500, args.train_batch_size),
                  num_epochs=5)
        .debugging(seed=args.seed)
    )
    algo = config.build_algo()
    for i in range(args.iterations):
        result = algo.train()
        ret = result.get("env_runners", {}).get("episode_return_mean", float("nan"))
        steps = result.get("num_env_steps_sampled_lifetime", 0)
        print(f"iteration {i + 1}/{args.iterations}: {steps} env steps, episode return {ret:.2f}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    algo.save_to_path(str((args.out / "checkpoint").resolve()))

    module = algo.get_module()

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = module.forward_inference({Columns.OBS: torch.from_numpy(np.asarray(obs, np.float32))})
        mean = out[Columns.ACTION_DIST_INPUTS][:, :2]  # a diagonal Gaussian: means, then log stds
        return np.clip(mean.numpy(), -1.0, 1.0)

    cells = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=args.trials, horizon=args.horizon,
                 seed=args.eval_seed, force=True)
    mine = huauv.evaluate(act, out=args.out / "eval", name="rllib-ppo", **cells)
    bug2 = huauv.evaluate(huauv.policy("bug2"), out=args.out / "eval_bug2", **cells)
    print(mine["table"])
    print(bug2["table"])
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
