"""DSAC training on Ray: the paper's K workers and one central learner, past one machine.

    python -m huauv.train --ray auto --out runs/NAME --workers 8 --episodes 2500

Each worker is a Ray actor holding a Rust training worker (its environment and the round's copy
of the actor); the learner is a Ray actor holding the Rust learner, the shared replay buffer, the
logs and the checkpoints, placed on the driver's node so that the run folder is where the
driver is. Every round the learner's actor goes out through Ray's object store once, each worker
takes its steps with it, and the learner takes the rounds' transitions in worker order and makes
the updates the update-to-data ratio allows: the same rounds as ``huauv train``, so with the same
settings the run folder holds the same logs, buffer and networks, bit for bit, and
``huauv eval --policy dsac:RUN`` and ``huauv train --resume RUN`` work on it.

Settings are ``huauv train``'s flags with underscores (``episode_steps=2000``, ``guarded=False``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import _huauv


def _ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - ray is an optional dependency
        raise ImportError("huauv.train needs Ray: pip install 'ray>=2.40'") from e
    return ray


def _actors(ray):
    @ray.remote
    class WorkerActor:
        def __init__(self, spec_json: str):
            self.worker = _huauv.TrainWorker(spec_json)

        def round(self, actor_json: str, random: bool) -> str:
            return self.worker.round(actor_json, random)

    @ray.remote
    class LearnerActor:
        def __init__(self, settings: dict[str, Any]):
            self.trainer = _huauv.Trainer(**settings)

        def worker_specs(self) -> list[str]:
            return self.trainer.worker_specs()

        def state(self) -> tuple[bool, bool, dict]:
            return self.trainer.done(), self.trainer.random_round(), self.trainer.progress()

        def actor_json(self) -> str:
            return self.trainer.actor_json()

        def round(self, *outputs: str) -> tuple[bool, bool, dict]:
            self.trainer.round(list(outputs))
            return self.state()

        def finish(self) -> str:
            return self.trainer.finish()

    return WorkerActor, LearnerActor


def train(
    *,
    ray_address: str | None = None,
    worker_cpus: float = 1.0,
    learner_cpus: float = 1.0,
    progress: bool = True,
    **settings: Any,
) -> Path:
    """Trains (``out=``) or resumes (``resume=``) a run with Ray actors, in lock-step rounds;
    returns the final checkpoint's folder. Connects to ``ray_address`` (``"auto"``: the running
    cluster) unless Ray is already initialised in this process."""
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in settings.items()}
    _huauv.check_train(**settings)
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=ray_address, include_dashboard=False, log_to_driver=False)
    WorkerActor, LearnerActor = _actors(ray)
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
    learner = LearnerActor.options(num_cpus=learner_cpus, scheduling_strategy=here).remote(settings)
    specs = ray.get(learner.worker_specs.remote())
    workers = [WorkerActor.options(num_cpus=worker_cpus).remote(spec) for spec in specs]
    done, random, state = ray.get(learner.state.remote())
    bar = _bar(progress, settings.get("episodes", 2500), state["episodes"])
    while not done:
        actor = learner.actor_json.remote()
        outputs = [w.round.remote(actor, random) for w in workers]
        done, random, state = ray.get(learner.round.remote(*outputs))
        if bar is not None:
            bar.n = state["episodes"]
            bar.set_postfix(updates=state["updates"], env_steps=state["env_steps"], refresh=False)
            bar.refresh()
    checkpoint = Path(ray.get(learner.finish.remote()))
    if bar is not None:
        bar.close()
    for actor_handle in [*workers, learner]:
        ray.kill(actor_handle)
    return checkpoint


def _bar(enabled: bool, total: int, start: int):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=start, unit="episode", desc="train (ray)")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m huauv.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ray", dest="ray_address", default="auto",
                   help="the cluster's address (auto: the running one; local: start one here)")
    p.add_argument("--out", type=Path)
    p.add_argument("--resume", type=Path)
    p.add_argument("--worker-cpus", type=float, default=1.0)
    p.add_argument("--learner-cpus", type=float, default=1.0)
    for flag, kind in [("scene", str), ("domain", str), ("episodes", int), ("workers", int), ("seed", int),
                       ("episode-steps", int), ("updates-per-step", float), ("warmup-steps", int),
                       ("batch-size", int), ("hidden", int), ("quantiles", int), ("checkpoint-every", int),
                       ("episode-end", str), ("guard-action", str), ("guard-penalty", float),
                       ("approach-reward", float), ("config", Path), ("device", str)]:
        p.add_argument(f"--{flag}", type=kind)
    p.add_argument("--unguarded", action="store_true")
    args = vars(p.parse_args(argv))
    ray_address = args.pop("ray_address")
    worker_cpus, learner_cpus = args.pop("worker_cpus"), args.pop("learner_cpus")
    unguarded = args.pop("unguarded")
    settings = {k: v for k, v in args.items() if v is not None}
    if unguarded:
        settings["guarded"] = False
    settings["command"] = "python -m huauv.train " + " ".join(sys.argv[1:] if argv is None else argv)
    checkpoint = train(ray_address=None if ray_address == "local" else ray_address, worker_cpus=worker_cpus,
                       learner_cpus=learner_cpus, **settings)
    print(f"checkpoint: {checkpoint}")


if __name__ == "__main__":
    main()
