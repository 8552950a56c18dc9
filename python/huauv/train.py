"""DSAC and PPO training on Ray: the paper's K workers and one central learner, past one
machine; or PPO's collectors of the native vector env feeding its learner.

    python -m huauv.train --ray auto --out runs/NAME --workers 8 --episodes 2500
    python -m huauv.train --algo ppo --ray auto --out runs/NAME --collectors 4 --envs 256 --env-steps 1000000

Each worker actor holds ``envs_per_actor`` of the run's Rust training workers (a vector of
environments in one process, stepped with the round's copy of the actor); the learner is a Ray actor holding the Rust learner, the shared replay buffer, the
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
import contextlib
import json
import math
import os
import signal
import sys
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

from . import _huauv
from .errors import ArgumentError, Error, PlacementError


def _ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - ray is an optional dependency
        raise ImportError("huauv.train needs Ray: pip install 'ray>=2.40'") from e
    return ray


# --- Fitting the run's actors to the cluster -------------------------------------------------
# Ray queues an actor whose resources no node has free and never says so: a run that asks for
# more CPUs than the cluster has would wait forever with nothing printed. The run's request is
# held against the cluster's nodes before any actor starts (pure functions, tested without Ray).

#: Ray's resource precision: amounts are multiples of 1/10000 (fractions of a CPU or GPU).
_RAY_QUANTUM = 1e-4
#: Slack for float sums (0.1 + 0.2 CPUs), well under Ray's quantum.
_EPS = 1e-9


@dataclass(frozen=True)
class NodeResources:
    """One alive node of the cluster: its id and the CPUs and GPUs it declares to Ray."""

    node_id: str
    cpus: float
    gpus: float = 0.0


@dataclass(frozen=True)
class ResourceAsk:
    """What a run asks of Ray: ``worker_actors`` actors of ``worker_cpus`` each (the run's
    ``workers`` in groups of ``envs_per_actor``) and a learner of ``learner_cpus`` and
    ``learner_gpus`` on the driver's node."""

    workers: int
    envs_per_actor: int
    worker_cpus: float
    learner_cpus: float
    learner_gpus: float = 0.0

    @property
    def worker_actors(self) -> int:
        return -(-self.workers // self.envs_per_actor)

    @property
    def total_cpus(self) -> float:
        return self.learner_cpus + self.worker_actors * self.worker_cpus


def _ray_amount(x: float) -> float:
    """The largest amount of CPUs Ray takes that is not above `x` (a multiple of its quantum)."""
    return round(math.floor(x / _RAY_QUANTUM + 1e-6) * _RAY_QUANTUM, 4)


def _actors_that_fit(free_cpus: Sequence[float], cpus_each: float) -> int | float:
    """How many actors of `cpus_each` the nodes hold (an actor runs on one node)."""
    if cpus_each <= 0:
        return math.inf
    return sum(math.floor(f / cpus_each + _EPS) for f in free_cpus if f > 0)


def _largest_share(free_cpus: Sequence[float], actors: int) -> float | None:
    """The most CPUs each of `actors` actors can ask for and all still fit (None: no CPU free)."""
    # The best share fills some node exactly: one of free / k for k actors on that node. The
    # smaller the share the more actors fit, so the first candidate that fits, largest first, is
    # found by bisection.
    candidates = sorted({_ray_amount(f / k) for f in free_cpus if f > 0 for k in range(1, actors + 1)} - {0.0},
                        reverse=True)
    lo, hi = 0, len(candidates)
    while lo < hi:
        mid = (lo + hi) // 2
        if _actors_that_fit(free_cpus, candidates[mid]) >= actors:
            hi = mid
        else:
            lo = mid + 1
    return candidates[lo] if lo < len(candidates) else None


def _cpus(x: float) -> str:
    return f"{x:g} CPU" + ("" if x == 1 else "s")


def placement_problem(ask: ResourceAsk, nodes: Sequence[NodeResources], driver_node: str,
                      can_change_workers: bool = True, kind: str = "worker") -> str | None:
    """Why `ask` cannot be placed on `nodes` (None: it can), naming what was asked, what the
    cluster has, and the flags that would fit. The learner runs on the driver's node, each worker
    actor on any one node. `kind` "collector": the actors are PPO's collectors (``--collectors``
    of them, one vector of envs each, so no ``--envs-per-actor``)."""
    for name, value in (("worker_cpus", ask.worker_cpus), ("learner_cpus", ask.learner_cpus),
                        ("learner_gpus", ask.learner_gpus)):
        if value < 0:
            raise ArgumentError(f"{name} {value:g}: not negative")
    if ask.envs_per_actor < 1:
        raise ArgumentError(f"envs_per_actor {ask.envs_per_actor}: at least 1")
    driver = next((n for n in nodes if n.node_id == driver_node), NodeResources(driver_node, 0.0, 0.0))
    if ask.learner_gpus > driver.gpus + _EPS:
        return (f"learner_gpus {ask.learner_gpus:g}: the driver's node, where the learner runs, has {driver.gpus:g} "
                "GPU(s) in Ray (start it with `ray start --num-gpus N`, or leave learner_gpus at 0)")
    layout = ", ".join(_cpus(n.cpus) for n in nodes)
    where = f"the cluster has {_cpus(sum(n.cpus for n in nodes))} on {len(nodes)} node(s) ({layout})"
    if ask.learner_cpus > driver.cpus + _EPS:
        return (f"learner_cpus {ask.learner_cpus:g}: the driver's node, where the learner runs, has "
                f"{_cpus(driver.cpus)} in Ray ({where}); it would fit with `--learner-cpus {_ray_amount(driver.cpus):g}` "
                f"(learner_cpus={_ray_amount(driver.cpus):g}), or run the driver on a larger node")
    free = [n.cpus - (ask.learner_cpus if n.node_id == driver.node_id else 0.0) for n in nodes]
    fit = _actors_that_fit(free, ask.worker_cpus)
    if fit >= ask.worker_actors:
        return None
    n = ask.worker_actors
    grouping = "" if ask.envs_per_actor == 1 else f" ({ask.workers} workers, {ask.envs_per_actor} per actor)"
    fixes = []
    share = _largest_share(free, n)
    if share is not None:
        fixes.append(f"`--worker-cpus {share:g}`")
    if fit >= 1:
        per_actor = -(-ask.workers // fit)
        if kind == "worker":
            fixes.append(f"`--envs-per-actor {per_actor}`")
        if can_change_workers:
            fixes.append(f"`--{kind}s {fit * ask.envs_per_actor}`")
    fits = ("It would fit with " + " or ".join(fixes) + " (from Python: the same names with underscores)"
            if fixes else f"No CPU is left for the {kind}s: add nodes, or lower `--learner-cpus`.")
    return (f"the run asks for {_cpus(ask.total_cpus)}: {n} {kind} actor(s) of {_cpus(ask.worker_cpus)} each{grouping} "
            f"and the learner's {_cpus(ask.learner_cpus)} on the driver's node, but {where}, which holds "
            f"{fit} of the {kind} actors beside the learner; Ray would wait for the rest forever. {fits}")


def fit_to_local_cluster(ask: ResourceAsk, cpus: float) -> ResourceAsk:
    """`ask` sized to a one-node cluster of `cpus` that this run started (``--ray local``): the
    worker actors share what the learner leaves, or, where the learner would leave them too
    little, the learner and the workers share the CPUs equally. Unchanged if it fits."""
    n = ask.worker_actors
    if ask.total_cpus <= cpus + _EPS:
        return ask
    if ask.learner_cpus < cpus:
        share = _ray_amount((cpus - ask.learner_cpus) / n)
        if share > 0:
            return replace(ask, worker_cpus=min(share, ask.worker_cpus))
    share = _ray_amount(cpus / (n + 1))
    return replace(ask, worker_cpus=min(share, ask.worker_cpus), learner_cpus=min(share, ask.learner_cpus))


def cluster_nodes(ray) -> list[NodeResources]:
    """The cluster's alive nodes and the CPUs and GPUs each declares."""
    return [NodeResources(n["NodeID"], float(n.get("Resources", {}).get("CPU", 0.0)),
                          float(n.get("Resources", {}).get("GPU", 0.0)))
            for n in ray.nodes() if n.get("Alive", True)]


def fit_to_cluster(ray, ask: ResourceAsk, size_to_fit: bool, can_change_workers: bool,
                   kind: str = "worker") -> ResourceAsk:
    """The run's request held against the cluster before any actor starts: Ray would
    otherwise queue an actor no node can hold, forever and without a word. `size_to_fit`: the
    cluster is this run's own (``--ray local``), so a request larger than it is shrunk to fit
    (one line on stderr says so) instead of refused with :class:`PlacementError`."""
    nodes = cluster_nodes(ray)
    here = ray.get_runtime_context().get_node_id()
    problem = placement_problem(ask, nodes, here, can_change_workers, kind)
    if problem is None:
        return ask
    if size_to_fit and len(nodes) == 1 and ask.learner_gpus <= nodes[0].gpus:
        fitted = fit_to_local_cluster(ask, nodes[0].cpus)
        if placement_problem(fitted, nodes, here, kind=kind) is None:
            print(f"huauv.train: the local Ray cluster has {_cpus(nodes[0].cpus)}, the run asks for "
                  f"{_cpus(ask.total_cpus)} (learner {ask.learner_cpus:g}, {ask.worker_actors} {kind} actor(s) "
                  f"of {ask.worker_cpus:g}): sized to fit, --learner-cpus {fitted.learner_cpus:g} "
                  f"--worker-cpus {fitted.worker_cpus:g}", file=sys.stderr, flush=True)
            return fitted
    raise PlacementError(problem)


def _placement(ray) -> dict[str, Any]:
    """The node an actor runs on and the GPUs Ray lent it."""
    return dict(node=ray.get_runtime_context().get_node_id(), gpu_ids=ray.get_gpu_ids())


@contextlib.contextmanager
def _checkpoint_on_interrupt(ray, learner, actors):
    """Around a run: on KeyboardInterrupt the `learner()` actor writes a checkpoint first (and
    says where); whatever happens, the `actors()` are stopped. Callables, as a run replaces its
    actors when they die."""
    try:
        yield
    except KeyboardInterrupt:
        try:
            print(f"interrupted: checkpoint written to {ray.get(learner().checkpoint.remote())}", file=sys.stderr)
        finally:
            raise
    finally:
        for handle in actors():
            ray.kill(handle)


def _actors(ray):
    # A dead worker is not restarted by Ray: the driver starts a new one from the learner's
    # respawn spec, which knows where the lost worker's last delivered round ended.
    @ray.remote(max_restarts=0)
    class WorkerActor:
        """Several of the run's workers (a vector of environments) in one process."""

        def __init__(self, spec_jsons: list[str]):
            self.workers = [_huauv.TrainWorker(spec) for spec in spec_jsons]

        def round(self, actor: bytes, random: bool, version: int) -> list[tuple[str, int]]:
            return [(w.round(actor, random), version) for w in self.workers]

        def pid(self) -> int:
            return os.getpid()

        def placement(self) -> dict[str, Any]:
            return _placement(ray)

    @ray.remote(max_restarts=0)
    class LearnerActor:
        def __init__(self, settings: dict[str, Any]):
            self.trainer = _huauv.Trainer(**settings)
            self.version = 0  # actors published so far
            self.stale = 0

        def worker_specs(self) -> list[str]:
            return self.trainer.worker_specs()

        def respawn_spec(self, worker: int) -> str:
            return self.trainer.respawn_spec(worker)

        def state(self) -> dict[str, Any]:
            return dict(self.trainer.progress(), done=self.trainer.done(), random=self.trainer.random_round(),
                        version=self.version, stale_rounds=self.stale)

        @ray.method(num_returns=2)
        def actor_bytes(self) -> tuple[bytes, int]:
            """The round's actor and its version, as two objects: the driver passes the
            actor's reference on to the workers and reads only the version."""
            self.version += 1
            return self.trainer.actor_bytes(), self.version

        def round(self, outputs: list[tuple[str, int]]) -> dict[str, Any]:
            self.stale += sum(1 for _, version in outputs if version != self.version)
            self.trainer.round([o for o, _ in outputs])
            return self.state()

        def checkpoint(self) -> str:
            return self.trainer.checkpoint()

        def finish(self) -> str:
            return self.trainer.finish()

        def pid(self) -> int:
            return os.getpid()

        def placement(self) -> dict[str, Any]:
            """Where the learner is: its node, the GPUs Ray gave it, the device it computes on."""
            return dict(_placement(ray), device=self.trainer.device())

    return WorkerActor, LearnerActor


class RayTrainer:
    """A run on Ray, step by step (``train`` runs it to the end): the learner actor, the
    worker actors, and what the faults cost. Both modes, ``lockstep`` (``huauv train``'s rounds,
    bit for bit) and ``async`` (see ``train``)."""

    def __init__(self, settings: dict[str, Any], *, mode: str, worker_cpus: float, learner_cpus: float,
                 envs_per_actor: int = 1, learner_gpus: float = 0.0, max_learner_restarts: int = 3,
                 size_to_fit: bool = False):
        """`size_to_fit`: the cluster is this run's own (``--ray local``), so a request larger
        than it is shrunk to fit (one line on stderr says so) instead of refused."""
        if mode not in ("lockstep", "async"):
            raise ArgumentError(f"mode `{mode}`: lockstep or async")
        self.ray = _ray()
        if envs_per_actor < 1:
            raise ArgumentError(f"envs_per_actor {envs_per_actor}: at least 1")
        self.mode = mode
        self.envs_per_actor = envs_per_actor
        self.settings = settings
        ask = ResourceAsk(workers=_huauv.check_train(**settings), envs_per_actor=envs_per_actor,
                          worker_cpus=worker_cpus, learner_cpus=learner_cpus, learner_gpus=learner_gpus)
        ask = self._fit(ask, size_to_fit, can_change_workers="resume" not in settings)
        self.worker_cpus, self.learner_cpus, self.learner_gpus = ask.worker_cpus, ask.learner_cpus, ask.learner_gpus
        self.WorkerActor, self.LearnerActor = _actors(self.ray)
        self.lost_rounds = 0
        self.lost_steps = 0
        self.worker_restarts = 0
        self.learner_restarts = 0
        self.max_learner_restarts = max_learner_restarts
        self._start_learner(settings)

    def _fit(self, ask: ResourceAsk, size_to_fit: bool, can_change_workers: bool) -> ResourceAsk:
        return fit_to_cluster(self.ray, ask, size_to_fit, can_change_workers)

    def _start_learner(self, settings: dict[str, Any]) -> None:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        ray = self.ray
        # On the driver's node, so that the run folder is where the driver is.
        here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
        self.learner = self.LearnerActor.options(num_cpus=self.learner_cpus, num_gpus=self.learner_gpus,
                                                 scheduling_strategy=here).remote(settings)
        specs = ray.get(self.learner.worker_specs.remote())
        self.run_dir = Path(settings.get("out") or settings["resume"])
        self.steps_per_round = json.loads(specs[0])["config"]["steps_per_sync"]
        # Worker actor g holds the run's workers groups[g] (envs_per_actor of them).
        m = self.envs_per_actor
        self.groups = [list(range(i, min(i + m, len(specs)))) for i in range(0, len(specs), m)]
        self.workers = [self.WorkerActor.options(num_cpus=self.worker_cpus).remote([specs[i] for i in g])
                        for g in self.groups]
        self.state = ray.get(self.learner.state.remote())
        self.learner_placement = ray.get(self.learner.placement.remote())
        self.worker_placements = ray.get([w.placement.remote() for w in self.workers])

    def _respawn_worker(self, g: int) -> None:
        """Worker actor g died mid-round: its workers' rounds are lost (counted), and a new
        actor starts each of them after the episode its last delivered round ended in."""
        group = self.groups[g]
        self.lost_rounds += len(group)
        self.lost_steps += len(group) * self.steps_per_round
        self.worker_restarts += 1
        specs = self.ray.get([self.learner.respawn_spec.remote(i) for i in group])
        self.workers[g] = self.WorkerActor.options(num_cpus=self.worker_cpus).remote(specs)

    def _resume_learner(self) -> None:
        """The learner died: a new one resumes the run from its last checkpoint, with new
        workers (what it had learnt since that checkpoint is done again)."""
        self.learner_restarts += 1
        if self.learner_restarts > self.max_learner_restarts:
            raise RuntimeError(f"the learner died {self.learner_restarts} times; the last checkpoint is kept")
        for w in self.workers:
            self.ray.kill(w)
        resume = {k: v for k, v in self.settings.items() if k in RESUMABLE}
        resume.update(resume=str(self.run_dir), command=self.settings.get("command", "huauv.train"))
        self._start_learner(resume)

    def _check_interrupt(self) -> None:
        """After a round: on Ctrl-C (flagged by the handler `train` installs), a checkpoint
        first, then KeyboardInterrupt."""
        if _INTERRUPTED.is_set():
            raise KeyboardInterrupt

    def run(self, on_round=None) -> Path:
        """To the end of the run; returns the final checkpoint's folder. `on_round(self)` is
        called after each round the learner takes. Ctrl-C writes a checkpoint first, then
        raises KeyboardInterrupt."""
        ray = self.ray
        with _checkpoint_on_interrupt(ray, lambda: self.learner, lambda: [*self.workers, self.learner]):
            while not self.state["done"]:
                try:
                    if self.mode == "lockstep":
                        self._lockstep_round()
                        if on_round is not None:
                            on_round(self)
                        self._check_interrupt()
                    else:
                        self._async_rounds(on_round)
                except ray.exceptions.ActorDiedError as e:
                    if not self._learner_alive():
                        self._resume_learner()
                    else:
                        raise e
            return Path(ray.get(self.learner.finish.remote()))

    def _learner_alive(self) -> bool:
        try:
            self.ray.get(self.learner.pid.remote(), timeout=30)
            return True
        except (self.ray.exceptions.ActorDiedError, self.ray.exceptions.GetTimeoutError):
            return False

    def _publish_actor(self):
        """The learner's actor, in the object store once (a reference, for the workers to
        read), and its version."""
        actor_ref, version_ref = self.learner.actor_bytes.remote()
        return actor_ref, self.ray.get(version_ref)

    def _round_outputs(self, actor, random: bool, version: int) -> list:
        """Every worker's round with `actor`; a worker that dies is replaced and its round run
        again by the new worker (the dead one's steps are lost, counted)."""
        ray = self.ray
        pending = {i: w.round.remote(actor, random, version) for i, w in enumerate(self.workers)}
        outputs = {}
        while pending:
            for i, ref in list(pending.items()):
                try:
                    outputs[i] = ray.get(ref)
                    del pending[i]
                except ray.exceptions.ActorDiedError:
                    self._respawn_worker(i)
                    pending[i] = self.workers[i].round.remote(actor, random, version)
        return [o for g in range(len(self.workers)) for o in outputs[g]]

    def _lockstep_round(self) -> None:
        actor, version = self._publish_actor()
        outputs = self._round_outputs(actor, self.state["random"], version)
        self.state = self.ray.get(self.learner.round.remote(outputs))

    def _async_rounds(self, on_round=None) -> None:
        """Workers never wait for the learner: each starts its next round, with the newest
        actor, as soon as its last one is in; the learner takes the rounds as they come, at
        most `2 K` queued (a worker whose round would overflow the queue waits for it)."""
        ray = self.ray
        actor, version = self._publish_actor()
        actor_updates = self.state["updates"]
        random = self.state["random"]
        inflight = {w.round.remote(actor, random, version): i for i, w in enumerate(self.workers)}
        queue: list = []
        limit = 2 * len(self.workers)
        while not self.state["done"]:
            ready, _ = ray.wait(list(inflight), num_returns=1)
            ref = ready[0]
            i = inflight.pop(ref)
            try:
                ray.get(ref)
            except ray.exceptions.ActorDiedError:
                self._respawn_worker(i)
            else:
                queue.append(self.learner.round.remote(ref))
            while len(queue) > limit or (queue and ray.wait(queue, timeout=0)[0]):
                self.state = ray.get(queue.pop(0))
                if on_round is not None:
                    on_round(self)
                self._check_interrupt()
                if self.state["updates"] > actor_updates:
                    actor, version = self._publish_actor()
                    actor_updates = self.state["updates"]
                random = self.state["random"]
            if not self.state["done"]:
                inflight[self.workers[i].round.remote(actor, random, version)] = i
        for ref in queue:
            self.state = ray.get(ref)
        for ref in inflight:
            try:
                ray.get(ref)
            except ray.exceptions.ActorDiedError:
                pass

    def summary(self) -> dict[str, Any]:
        return dict(self.state, lost_rounds=self.lost_rounds, lost_steps=self.lost_steps,
                    worker_restarts=self.worker_restarts, learner_restarts=self.learner_restarts,
                    learner=self.learner_placement, workers=self.worker_placements,
                    resources=dict(worker_cpus=self.worker_cpus, learner_cpus=self.learner_cpus,
                                   learner_gpus=self.learner_gpus))


# --- PPO: collectors as Ray actors -------------------------------------------------------------
# The learner's side of a PPO run (`_huauv.PpoTrainer`: networks, reward scale, GAE, updates,
# iterations.csv, checkpoints) in one actor on the driver's node; each collector
# (`_huauv.PpoCollector`: a block of the run's envs on the native vector env) in its own actor.
# The weights go out once per iteration through the object store; the rollouts come back as bytes
# and are passed to the learner by reference, not through the driver.


def _ppo_actors(ray):
    @ray.remote(max_restarts=0)
    class PpoCollectorActor:
        """One block of the run's envs, stepped with the weights it is sent."""

        def __init__(self, spec_json: str):
            self.collector = _huauv.PpoCollector(spec_json)

        def rollout(self, weights: bytes) -> bytes:
            return self.collector.rollout(weights)

        def pid(self) -> int:
            return os.getpid()

        def placement(self) -> dict[str, Any]:
            return dict(_placement(ray), first_env=self.collector.first_env, envs=self.collector.envs)

    @ray.remote(max_restarts=0)
    class PpoLearnerActor:
        def __init__(self, settings: dict[str, Any]):
            self.trainer = _huauv.PpoTrainer(**settings)
            self.taken = 0

        def collector_specs(self, collectors: int) -> list[str]:
            return self.trainer.collector_specs(collectors)

        @ray.method(num_returns=2)
        def weights(self) -> tuple[bytes, int]:
            """The weights and the iteration they are of, as two objects: the driver passes
            the weights' reference on to the collectors and reads only the iteration."""
            return self.trainer.weights(), self.trainer.state()["iterations"]

        def iterate(self, *rollouts: bytes) -> dict[str, Any]:
            self.taken += len(rollouts)
            self.trainer.iterate(list(rollouts))
            return self.state()

        def take(self, rollout: bytes) -> dict[str, Any]:
            self.taken += 1
            self.trainer.take(rollout)
            return self.state()

        def state(self) -> dict[str, Any]:
            return dict(self.trainer.state(), rollouts_taken=self.taken)

        def checkpoint(self) -> str:
            return self.trainer.checkpoint()

        def pid(self) -> int:
            return os.getpid()

        def placement(self) -> dict[str, Any]:
            return _placement(ray)

    return PpoCollectorActor, PpoLearnerActor


class PpoRayTrainer:
    """A PPO run on Ray (``train(algo="ppo")`` runs it to the end): the learner actor and
    ``collectors`` collector actors, each stepping an equal block of the run's envs. Modes:
    ``lockstep`` (each iteration the weights go out once, every collector rolls out its envs, the
    learner takes the rollouts in env order: ``huauv train --algo ppo``'s batches) and ``async``
    (a collector starts its next rollout at once, with the newest weights it has; the learner
    makes a batch of the first rollouts to come, the run's envs' worth, and counts those that
    acted with older weights than its newest, ``stale_rollouts``)."""

    def __init__(self, settings: dict[str, Any], *, mode: str = "lockstep", collectors: int = 1,
                 worker_cpus: float = 1.0, learner_cpus: float = 1.0, size_to_fit: bool = False):
        if mode not in ("lockstep", "async"):
            raise ArgumentError(f"mode `{mode}`: lockstep or async")
        if not isinstance(collectors, int) or isinstance(collectors, bool) or collectors < 1:
            raise ArgumentError(f"collectors {collectors!r}: a whole number, at least 1")
        self.ray = _ray()
        self.mode = mode
        self.settings = settings
        self.envs = _huauv.check_train_ppo(collectors, **settings)
        ask = ResourceAsk(workers=collectors, envs_per_actor=1, worker_cpus=worker_cpus, learner_cpus=learner_cpus)
        ask = fit_to_cluster(self.ray, ask, size_to_fit, can_change_workers=True, kind="collector")
        self.worker_cpus, self.learner_cpus = ask.worker_cpus, ask.learner_cpus
        self.CollectorActor, self.LearnerActor = _ppo_actors(self.ray)
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        ray = self.ray
        # On the driver's node, so that the run folder is where the driver is.
        here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
        self.learner = self.LearnerActor.options(num_cpus=self.learner_cpus, scheduling_strategy=here).remote(settings)
        self.run_dir = Path(settings.get("out") or settings["resume"])
        specs = ray.get(self.learner.collector_specs.remote(collectors))
        # Spread over the nodes (best effort): more machines, more env steps.
        self.collectors = [self.CollectorActor.options(num_cpus=self.worker_cpus, scheduling_strategy="SPREAD")
                           .remote(spec) for spec in specs]
        self.state = ray.get(self.learner.state.remote())
        self.learner_placement = ray.get(self.learner.placement.remote())
        self.collector_placements = ray.get([c.placement.remote() for c in self.collectors])
        self._start_steps = self.state["env_steps"]
        self._wall_s = 0.0

    def run(self, on_iteration=None) -> Path:
        """To the end of the run; returns the checkpoint's folder. `on_iteration(self)` is
        called after each iteration the learner makes. Ctrl-C writes a checkpoint first, then
        raises KeyboardInterrupt."""
        import time

        ray = self.ray
        start = time.perf_counter()
        with _checkpoint_on_interrupt(ray, lambda: self.learner, lambda: [*self.collectors, self.learner]):
            if self.mode == "lockstep":
                while not self.state["done"]:
                    weights, _ = self.learner.weights.remote()
                    rollouts = [c.rollout.remote(weights) for c in self.collectors]
                    self.state = ray.get(self.learner.iterate.remote(*rollouts))
                    if on_iteration is not None:
                        on_iteration(self)
                    if _INTERRUPTED.is_set():
                        raise KeyboardInterrupt
            else:
                self._async(on_iteration)
            self._wall_s = time.perf_counter() - start
            return self.run_dir / "checkpoint"

    def _publish(self):
        weights, iteration = self.learner.weights.remote()
        return weights, self.ray.get(iteration)

    def _async(self, on_iteration) -> None:
        """Collectors never wait for the learner: each starts its next rollout, with the newest
        weights, as soon as its last one is in; the learner takes the rollouts as they come, at
        most 2 x collectors queued (a collector whose rollout would overflow the queue waits)."""
        ray = self.ray
        weights, version = self._publish()
        inflight = {c.rollout.remote(weights): i for i, c in enumerate(self.collectors)}
        queue: list = []
        limit = 2 * len(self.collectors)
        while not self.state["done"]:
            ready, _ = ray.wait(list(inflight), num_returns=1)
            i = inflight.pop(ready[0])
            queue.append(self.learner.take.remote(ready[0]))
            while len(queue) > limit or (queue and ray.wait(queue, timeout=0)[0]):
                before = self.state["iterations"]
                self.state = ray.get(queue.pop(0))
                if self.state["iterations"] > before and on_iteration is not None:
                    on_iteration(self)
                if _INTERRUPTED.is_set():
                    raise KeyboardInterrupt
                if self.state["iterations"] > version:
                    weights, version = self._publish()
            if not self.state["done"]:
                inflight[self.collectors[i].rollout.remote(weights)] = i
        # Rollouts queued after the last iteration are dropped by the learner (counted); those
        # still being collected are abandoned with their actors.
        for ref in queue:
            self.state = ray.get(ref)

    def summary(self) -> dict[str, Any]:
        steps = self.state["env_steps"] - self._start_steps
        return dict(self.state, mode=self.mode, collectors=len(self.collectors), wall_s=self._wall_s,
                    env_steps_per_s=steps / self._wall_s if self._wall_s > 0 else None,
                    learner=self.learner_placement, collector_placements=self.collector_placements,
                    resources=dict(worker_cpus=self.worker_cpus, learner_cpus=self.learner_cpus))


#: Set by the SIGINT handler that `train` installs: a Ctrl-C is acted on between rounds, where a
#: checkpoint can be written, not wherever Ray's own code happens to be.
_INTERRUPTED = threading.Event()


#: Settings a resumed run may be given (the others are the run's own: see `huauv train --resume`).
RESUMABLE = ("episodes", "episode_steps", "updates_per_step", "checkpoint_every", "approach_reward", "device")


def train(
    *,
    ray_address: str | None = None,
    mode: str = "lockstep",
    worker_cpus: float = 1.0,
    envs_per_actor: int = 1,
    learner_cpus: float = 1.0,
    learner_gpus: float = 0.0,
    local_cpus: int | None = None,
    progress: bool = True,
    algo: str = "dsac",
    collectors: int | None = None,
    **settings: Any,
) -> Path:
    """Trains (``out=``) or resumes (``resume=``) a run with Ray actors; returns the final
    checkpoint's folder. Connects to ``ray_address`` (``"auto"``: the running cluster;
    ``"local"``: a new one-node cluster of this machine, of ``local_cpus`` CPUs if given) unless
    Ray is already initialised in this process.

    The run's actors are held against the cluster before any starts: one that no node could
    hold raises :class:`huauv.errors.PlacementError` at once (what was asked, what the cluster
    has, the flags that would fit), where Ray would wait for it forever. On a ``"local"``
    cluster, this run's own, the CPUs asked are shrunk to fit instead, and a line on stderr
    says so.

    ``mode="lockstep"`` follows ``huauv train``'s rounds, bit for bit. ``mode="async"`` is for
    throughput: a worker starts its next round as soon as its last one is delivered, with the
    newest actor it has, and the learner takes rounds as they come; the rounds that acted with
    an actor older than the learner's newest are counted (``stale_rounds``). Not bit-reproducible
    (the order of the rounds depends on timing).

    The learner runs on the driver's node, with ``learner_cpus`` and ``learner_gpus`` reserved
    for it; it computes on a GPU with ``device="wgpu"`` (the package built with the ``gpu``
    feature), the workers on CPUs either way.

    Faults: a worker actor that dies is replaced, its round's steps lost (counted, never played
    twice); a learner actor that dies is replaced by one resumed from the last checkpoint; Ctrl-C
    writes a checkpoint and raises KeyboardInterrupt.

    ``algo="ppo"``: PPO (``huauv train --algo ppo``'s settings: ``envs``, ``env_steps``,
    ``config``, ...) with ``collectors`` collector actors (1 by default) of ``worker_cpus`` each,
    each stepping an equal block of the run's envs; see :class:`PpoRayTrainer` for the two modes.
    ``lockstep`` writes the run ``huauv train --algo ppo`` writes. Ctrl-C writes a checkpoint; a
    lost actor ends the run (resume it from its last checkpoint)."""
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in settings.items()}
    if algo not in ("dsac", "ppo"):
        raise ArgumentError(f"algo `{algo}`: dsac or ppo")
    if algo == "ppo":
        for name, value, default in (("envs_per_actor", envs_per_actor, 1), ("learner_gpus", learner_gpus, 0.0)):
            if value != default:
                raise ArgumentError(f"{name} {value}: a DSAC setting (PPO's learner is on the CPU, and each "
                                    "collector is one vector of envs; give `collectors`)")
        _huauv.check_train_ppo(1 if collectors is None else collectors, **settings)
    elif collectors is not None:
        raise ArgumentError(f"collectors {collectors}: a setting of algo=\"ppo\" (DSAC's are `workers`)")
    else:
        _huauv.check_train(**settings)
    if local_cpus is not None and ray_address != "local":
        raise ArgumentError(f"local_cpus {local_cpus}: only for a cluster started here (ray_address=\"local\")")
    _INTERRUPTED.clear()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, lambda *_: _INTERRUPTED.set())
    try:
        if algo == "ppo":
            return _train_ppo(ray_address, mode, collectors or 1, worker_cpus, learner_cpus, local_cpus, progress,
                              settings)
        return _train(ray_address, mode, worker_cpus, learner_cpus, learner_gpus, envs_per_actor, local_cpus,
                      progress, settings)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _connect(ray_address, local_cpus) -> bool:
    """Ray initialised for the run (unless it already is); whether the cluster was started here."""
    ray = _ray()
    started_here = False
    if not ray.is_initialized():
        local = {} if local_cpus is None else dict(num_cpus=local_cpus)
        ray.init(address=ray_address, include_dashboard=False, log_to_driver=False,
                 **(local if ray_address == "local" else {}))
        started_here = ray_address == "local"
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt
    return started_here


def _train_ppo(ray_address, mode, collectors, worker_cpus, learner_cpus, local_cpus, progress, settings) -> Path:
    started_here = _connect(ray_address, local_cpus)
    trainer = PpoRayTrainer(settings, mode=mode, collectors=collectors, worker_cpus=worker_cpus,
                            learner_cpus=learner_cpus, size_to_fit=started_here)
    bar = _bar(progress, trainer.state["total_iterations"], trainer.state["iterations"], unit="iteration",
               desc=f"train ppo (ray, {mode})")

    def show(t: PpoRayTrainer) -> None:
        if bar is not None:
            bar.n = t.state["iterations"]
            last = t.state["last"] or {}
            bar.set_postfix(env_steps=t.state["env_steps"], mean_return=last.get("mean_return"), refresh=False)
            bar.refresh()

    try:
        checkpoint = trainer.run(on_iteration=show)
    finally:
        if bar is not None:
            bar.close()
    train.last_summary = trainer.summary()  # type: ignore[attr-defined]
    return checkpoint


def _train(ray_address, mode, worker_cpus, learner_cpus, learner_gpus, envs_per_actor, local_cpus, progress,
           settings) -> Path:
    started_here = _connect(ray_address, local_cpus)
    trainer = RayTrainer(settings, mode=mode, worker_cpus=worker_cpus, learner_cpus=learner_cpus,
                         learner_gpus=learner_gpus, envs_per_actor=envs_per_actor, size_to_fit=started_here)
    bar = _bar(progress, settings.get("episodes", 2500), trainer.state["episodes"])

    def show(t: RayTrainer) -> None:
        if bar is not None:
            bar.n = t.state["episodes"]
            bar.set_postfix(updates=t.state["updates"], env_steps=t.state["env_steps"], refresh=False)
            bar.refresh()

    try:
        checkpoint = trainer.run(on_round=show)
    finally:
        if bar is not None:
            bar.close()
    train.last_summary = trainer.summary()  # type: ignore[attr-defined]
    return checkpoint


def _bar(enabled: bool, total: int, start: int, unit: str = "episode", desc: str = "train (ray)"):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=start, unit=unit, desc=desc)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m huauv.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ray", dest="ray_address", default="auto",
                   help="the cluster's address (auto: the running one; local: start one here)")
    p.add_argument("--out", type=Path)
    p.add_argument("--resume", type=Path)
    p.add_argument("--worker-cpus", type=float, default=1.0,
                   help="CPUs reserved for each worker actor (with --ray local: shrunk to fit the machine)")
    p.add_argument("--learner-cpus", type=float, default=1.0,
                   help="CPUs reserved for the learner, on the driver's node")
    p.add_argument("--local-cpus", type=int,
                   help="with --ray local: the CPUs the cluster declares (default: this machine's)")
    p.add_argument("--learner-gpus", type=float, default=0.0,
                   help="GPUs reserved for the learner on the driver's node (with --device wgpu)")
    p.add_argument("--mode", choices=["lockstep", "async"], default="lockstep")
    p.add_argument("--algo", choices=["dsac", "ppo"], default="dsac",
                   help="dsac (K workers, one replay buffer) or ppo (collectors of the native vector env)")
    p.add_argument("--collectors", type=int,
                   help="with --algo ppo: collector actors, each an equal block of the run's --envs (default 1)")
    p.add_argument("--envs-per-actor", type=int, default=1,
                   help="the run's workers per worker actor (a vector of environments in one process)")
    for flag, kind in [("scene", str), ("domain", str), ("episodes", int), ("workers", int), ("seed", int),
                       ("episode-steps", int), ("updates-per-step", float), ("warmup-steps", int),
                       ("batch-size", int), ("hidden", int), ("quantiles", int), ("checkpoint-every", int),
                       ("episode-end", str), ("guard-action", str), ("guard-penalty", float),
                       ("guard-imitation", float), ("behaviour-imitation", float), ("init-actor", Path),
                       ("init-log-std", float), ("actor-frozen-updates", int), ("residual", str), ("range-memory", float),
                       ("range-memory-reach", float), ("range-memory-fill", str),
                       ("approach-reward", float), ("config", Path), ("device", str),
                       ("envs", int), ("env-steps", int), ("snapshot-every", int)]:
        p.add_argument(f"--{flag}", type=kind)
    p.add_argument("--unguarded", action="store_true")
    args = vars(p.parse_args(argv))
    ray_address = args.pop("ray_address")
    worker_cpus, learner_cpus, mode = args.pop("worker_cpus"), args.pop("learner_cpus"), args.pop("mode")
    learner_gpus, local_cpus = args.pop("learner_gpus"), args.pop("local_cpus")
    envs_per_actor = args.pop("envs_per_actor")
    unguarded = args.pop("unguarded")
    algo, collectors = args.pop("algo"), args.pop("collectors")
    settings = {k: v for k, v in args.items() if v is not None}
    if unguarded:
        settings["guarded"] = False
    if algo == "dsac":
        settings["command"] = "python -m huauv.train " + " ".join(sys.argv[1:] if argv is None else argv)
    if ray_address == "local":
        # A cluster of this machine only: on loopback (read when Ray is imported).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        checkpoint = train(ray_address=ray_address, mode=mode, worker_cpus=worker_cpus, learner_cpus=learner_cpus,
                           learner_gpus=learner_gpus, envs_per_actor=envs_per_actor, local_cpus=local_cpus,
                           algo=algo, collectors=collectors, **settings)
    except KeyboardInterrupt:
        sys.exit(130)
    except Error as e:
        # Bad input is the user's to fix: the message, not a traceback.
        p.exit(2, f"{p.prog}: error: {e}\n")
    print(f"checkpoint: {checkpoint}")
    print("summary: " + json.dumps(train.last_summary))  # type: ignore[attr-defined]


if __name__ == "__main__":
    main()
