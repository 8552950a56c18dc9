"""A Ray run that cannot be placed says so (issue 35, point 7): the run's actors are held
against the cluster's nodes before any starts. The arithmetic is tested without Ray; then the
documented `--ray local --workers 2` example on a 2-CPU machine, sized to fit, and a cluster
too small for the run, refused at once."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from huauv.errors import ArgumentError
from huauv.train import NodeResources, ResourceAsk, fit_to_local_cluster, placement_problem

ONE_NODE_2_CPUS = [NodeResources("head", 2.0)]
TWO_NODES_1_CPU = [NodeResources("head", 1.0, 1.0), NodeResources("other", 1.0)]


def ask(workers=2, envs_per_actor=1, worker_cpus=1.0, learner_cpus=1.0, learner_gpus=0.0) -> ResourceAsk:
    return ResourceAsk(workers=workers, envs_per_actor=envs_per_actor, worker_cpus=worker_cpus,
                       learner_cpus=learner_cpus, learner_gpus=learner_gpus)


def test_a_run_that_fits_is_left_alone():
    assert placement_problem(ask(worker_cpus=0.5), ONE_NODE_2_CPUS, "head") is None
    assert placement_problem(ask(worker_cpus=0.5, learner_cpus=0.5), TWO_NODES_1_CPU, "head") is None
    # Exactly full, in float arithmetic that does not sum exactly (3 x 0.1 + 0.7).
    assert placement_problem(ask(workers=3, worker_cpus=0.1, learner_cpus=0.7), [NodeResources("h", 1.0)], "h") is None
    assert fit_to_local_cluster(ask(worker_cpus=0.5), 2.0) == ask(worker_cpus=0.5)


def test_the_documented_example_on_two_cpus_is_refused_with_the_numbers_and_the_flags_that_fit():
    problem = placement_problem(ask(), ONE_NODE_2_CPUS, "head")
    assert problem is not None
    assert "the run asks for 3 CPUs: 2 worker actor(s) of 1 CPU each and the learner's 1 CPU" in problem
    assert "the cluster has 2 CPUs on 1 node(s) (2 CPUs)" in problem
    assert "holds 1 of the worker actors" in problem
    assert "`--worker-cpus 0.5` or `--envs-per-actor 2` or `--workers 1`" in problem
    # Each fix it names fits.
    for fixed in (ask(worker_cpus=0.5), ask(envs_per_actor=2), ask(workers=1)):
        assert placement_problem(fixed, ONE_NODE_2_CPUS, "head") is None


def test_an_actor_must_fit_on_one_node_not_in_the_clusters_total():
    # Two CPUs in all, but no node has two.
    problem = placement_problem(ask(workers=1, worker_cpus=2.0, learner_cpus=0.0), TWO_NODES_1_CPU, "head")
    assert problem is not None and "holds 0 of the worker actors" in problem
    assert "`--worker-cpus 1`" in problem and "--workers" not in problem
    # The learner is on the driver's node: its CPU there is not the workers'.
    assert placement_problem(ask(workers=2, worker_cpus=1.0, learner_cpus=0.5), TWO_NODES_1_CPU, "other") is not None
    assert placement_problem(ask(workers=1, worker_cpus=1.0, learner_cpus=1.0), TWO_NODES_1_CPU, "other") is None


def test_the_suggested_share_is_the_largest_that_fits():
    nodes = [NodeResources("a", 3.0), NodeResources("b", 2.0)]
    # Five actors: 3 on a and 2 on b at one CPU each fit; at more than one, fewer would.
    problem = placement_problem(ask(workers=5, worker_cpus=1.5, learner_cpus=0.0), nodes, "a")
    assert "`--worker-cpus 1`" in problem
    # Seven actors on the 2 CPUs of a node: 2/7 = 0.2857..., rounded down to Ray's 1/10000.
    problem = placement_problem(ask(workers=7, learner_cpus=0.0), ONE_NODE_2_CPUS, "head")
    assert "`--worker-cpus 0.2857`" in problem
    assert placement_problem(ask(workers=7, worker_cpus=0.2857, learner_cpus=0.0), ONE_NODE_2_CPUS, "head") is None


def test_a_resumed_run_is_not_told_to_change_its_workers():
    problem = placement_problem(ask(), ONE_NODE_2_CPUS, "head", can_change_workers=False)
    assert "`--worker-cpus 0.5` or `--envs-per-actor 2` (" in problem and "--workers" not in problem


def test_workers_grouped_per_actor_are_counted_as_actors():
    assert ask(workers=5, envs_per_actor=2).worker_actors == 3
    problem = placement_problem(ask(workers=5, envs_per_actor=2), [NodeResources("h", 3.0)], "h")
    assert "3 worker actor(s) of 1 CPU each (5 workers, 2 per actor)" in problem
    assert "`--envs-per-actor 3`" in problem


def test_a_learner_larger_than_the_drivers_node_is_refused():
    problem = placement_problem(ask(workers=1, worker_cpus=0.5, learner_cpus=2.0), TWO_NODES_1_CPU, "head")
    assert problem.startswith("learner_cpus 2: the driver's node, where the learner runs, has 1 CPU in Ray")
    assert "`--learner-cpus 1`" in problem


def test_gpus_the_drivers_node_lacks_are_refused_and_another_nodes_do_not_count():
    nodes = [NodeResources("head", 2.0, 0.0), NodeResources("gpu_node", 2.0, 4.0)]
    problem = placement_problem(ask(worker_cpus=0.5, learner_gpus=1.0), nodes, "head")
    assert problem.startswith("learner_gpus 1: the driver's node, where the learner runs, has 0 GPU(s)")
    assert placement_problem(ask(worker_cpus=0.5, learner_gpus=1.0), nodes, "gpu_node") is None


def test_negative_amounts_are_bad_arguments():
    with pytest.raises(ArgumentError, match="worker_cpus -1: not negative"):
        placement_problem(ask(worker_cpus=-1.0), ONE_NODE_2_CPUS, "head")


def test_a_local_cluster_shrinks_the_workers_first_then_shares_equally():
    # The documented example: the learner keeps its CPU, the two workers share the other.
    assert fit_to_local_cluster(ask(), 2.0) == ask(worker_cpus=0.5)
    # The default five workers on two CPUs.
    assert fit_to_local_cluster(ask(workers=5), 2.0) == ask(workers=5, worker_cpus=0.2)
    # A learner that takes the whole machine: everyone gets a third.
    assert fit_to_local_cluster(ask(), 1.0) == ask(worker_cpus=0.3333, learner_cpus=0.3333)
    # Never more than asked.
    assert fit_to_local_cluster(ask(worker_cpus=0.1, learner_cpus=4.0), 2.0).worker_cpus == 0.1


@pytest.mark.parametrize("cpus", [1.0, 2.0, 3.0, 16.0])
@pytest.mark.parametrize("workers", [1, 2, 3, 5, 7, 32])
@pytest.mark.parametrize("learner_cpus", [0.0, 0.5, 1.0, 2.0, 5.0])
def test_what_a_local_cluster_is_sized_to_always_fits(cpus, workers, learner_cpus):
    fitted = fit_to_local_cluster(ask(workers=workers, learner_cpus=learner_cpus), cpus)
    assert placement_problem(fitted, [NodeResources("h", cpus)], "h") is None
    assert 0 < fitted.worker_cpus <= 1.0 and fitted.learner_cpus <= learner_cpus


# With Ray: the documented example on a 2-CPU local cluster, and a cluster too small for a run.

def needs_ray() -> None:
    if os.environ.get("CI") == "true":
        import ray  # noqa: F401 - CI has it: a missing Ray fails there
    else:
        pytest.importorskip("ray")


TINY_FLAGS = ["--episode-steps", "100", "--warmup-steps", "100", "--hidden", "32", "--quantiles", "8",
              "--batch-size", "32", "--seed", "3"]


def train_cli(*args: str) -> subprocess.CompletedProcess:
    # A timeout so that a run left waiting for actors fails the test instead of hanging it.
    return subprocess.run([sys.executable, "-m", "huauv.train", *args], capture_output=True, text=True, timeout=420,
                          env=dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"))


def test_the_documented_local_example_on_two_cpus_is_sized_to_fit_and_trains(tmp_path):
    """docs/ray.md's `--ray local --workers 2`, default CPUs, on a 2-CPU machine."""
    needs_ray()
    out = tmp_path / "local"
    done = train_cli("--ray", "local", "--local-cpus", "2", "--out", str(out), "--workers", "2", "--episodes", "4",
                     *TINY_FLAGS)
    assert done.returncode == 0, done.stderr[-3000:]
    assert ("huauv.train: the local Ray cluster has 2 CPUs, the run asks for 3 CPUs (learner 1, 2 worker actor(s) "
            "of 1): sized to fit, --learner-cpus 1 --worker-cpus 0.5") in done.stderr
    assert f"checkpoint: {out / 'checkpoint'}" in done.stdout
    summary = json.loads(done.stdout.split("summary: ", 1)[1])
    assert summary["resources"] == dict(worker_cpus=0.5, learner_cpus=1.0, learner_gpus=0.0)
    assert summary["episodes"] >= 4 and len(summary["workers"]) == 2


def test_a_cluster_too_small_for_the_run_is_refused_at_once_with_the_flags_that_fit(tmp_path):
    """A running cluster (not this run's own, so nothing is shrunk): two nodes of one CPU, the
    learner's CPU and two workers of one CPU each."""
    needs_ray()
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        out = tmp_path / "refused"
        done = train_cli("--ray", cluster.address, "--out", str(out), "--workers", "2", "--episodes", "4", *TINY_FLAGS)
    finally:
        cluster.shutdown()
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert ("python -m huauv.train: error: the run asks for 3 CPUs: 2 worker actor(s) of 1 CPU each and the learner's "
            "1 CPU on the driver's node, but the cluster has 2 CPUs on 2 node(s) (1 CPU, 1 CPU)") in done.stderr
    assert "`--worker-cpus 0.5` or `--envs-per-actor 2` or `--workers 1`" in done.stderr
    assert not out.exists(), "refused before the learner opened the run"
