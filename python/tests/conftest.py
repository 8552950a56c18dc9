"""Shared helpers of the Python tests. They test the installed package (pip install ./python)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def huauv_cli() -> Path:
    """The `huauv` binary of this tree's cargo build (CARGO_TARGET_DIR honoured)."""
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    if not target.is_absolute():
        target = REPO / target
    exe = target / "release" / "huauv"
    if not exe.exists():
        if os.environ.get("CI") == "true":
            raise FileNotFoundError(f"{exe}: build it with `cargo build --release` first")
        pytest.skip(f"{exe} is not built")
    return exe


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(huauv_cli()), *args], capture_output=True, text=True, cwd=cwd, check=False)


def has_adapter() -> bool:
    """Whether a wgpu adapter (a GPU, or lavapipe) is likely present; CI installs lavapipe."""
    if os.environ.get("CI") == "true":
        return True
    return any(Path(p).exists() for p in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")) or bool(
        shutil.which("nvidia-smi")
    )


@pytest.fixture(scope="module")
def cluster():
    """A Ray cluster of two nodes of one CPU each on 127.0.0.1, as `ray start --head` and a second
    `ray start --address`; the head, the driver's node, also declares one GPU (`ray start
    --num-gpus 1`), for a learner. Ray itself is imported by the test module (skipped without it)."""
    import ray
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "num_gpus": 1})
    c.add_node(num_cpus=1)
    ray.init(address=c.address, include_dashboard=False, log_to_driver=False)
    assert c.address.startswith("127.0.0.1:"), c.address
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    yield c
    ray.shutdown()
    c.shutdown()
