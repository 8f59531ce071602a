"""Two real Ray nodes on loopback: env workers spread over both, the learner pinned by a resource."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.cluster import LocalCluster

pytestmark = pytest.mark.ray
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def two_nodes(tmp_path):
    cluster = LocalCluster(tmp_path)
    try:
        cluster.start_head(num_cpus=2)
        cluster.add_node(num_cpus=2, resources='{"learner_node": 1}')
        cluster.nodes = cluster.wait_for_nodes(2)
        yield cluster
    finally:
        cluster.stop()


def test_training_spreads_over_two_nodes(two_nodes, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "a2cper_dist.launch", "--address", two_nodes.address, "--workers", "2",
         "--total-env-steps", "3000", "--no-early-stop", "--metrics-port", "0", "--run-dir", str(run_dir),
         "--set", "eval.every_env_steps=1500", "--set", "eval.episodes=3", "--set", "replay.min_size=500",
         "--set", "resources.learner_resources={learner_node: 1}"],
        cwd=REPO, env=two_nodes.env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    placement = summary["placement"]
    node_ids = {n["id"] for n in two_nodes.nodes}
    learner_node = next(n["id"] for n in two_nodes.nodes if "learner_node" in n["resources"])
    assert set(placement["workers"]) == node_ids, "the env workers must run on both nodes"
    assert placement["learner"] == learner_node
    assert summary["env_steps"] >= 3000 and summary["updates"] > 0
    assert "2 env workers on 2 node(s)" in proc.stdout
