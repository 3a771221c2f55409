"""A real three-node Ray cluster on loopback: every node runs tasks, and losing a worker node
while an iteration's candidates train costs nothing but time (docs/CLUSTER.md).

The nodes are started with the same `ray start` commands as docker/entrypoint.sh, each in its own
process session so that killing one kills that node alone. Ray takes a worker node's temporary
folder from its head, so the worker nodes share the head's `--temp-dir`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from db.models import utcnow
from orchestrator.config import config_to_toml
from tests.support import (
    RayNode,
    drive_inline,
    final_state,
    free_ports,
    short_temp_dir,
    tiny_config,
    wait_for_nodes,
)

pytestmark = [pytest.mark.slow, pytest.mark.cluster]

ENV = os.environ | {"RAY_USAGE_STATS_ENABLED": "0"}
DONE_NODES = "SELECT DISTINCT node_id FROM jobs WHERE state = 'done' AND node_id IS NOT NULL"
CANDIDATES_TRAINING = "SELECT count(*) FROM jobs WHERE kind = 'candidate' AND state = 'running'"
NODES_AFTER = "SELECT DISTINCT node_id FROM jobs WHERE worker_started_at > ?"


@pytest.fixture
def three_nodes() -> Iterator[tuple[str, RayNode]]:
    """(address, one of the two worker nodes); every node is stopped also when the test fails."""
    port, *worker_ports = free_ports(3)
    temp = short_temp_dir()
    nodes: list[RayNode] = []
    try:
        nodes.append(
            RayNode(
                [
                    "--head",
                    f"--port={port}",
                    "--num-cpus=1",
                    "--node-ip-address=127.0.0.1",
                    "--include-dashboard=false",
                    f"--temp-dir={temp}",
                ],
                ready_port=port,
            )
        )
        for worker_port in worker_ports:
            nodes.append(
                RayNode(
                    [
                        f"--address=127.0.0.1:{port}",
                        "--num-cpus=1",
                        "--node-ip-address=127.0.0.1",
                        f"--node-manager-port={worker_port}",
                    ],
                    ready_port=worker_port,
                )
            )
        wait_for_nodes(f"127.0.0.1:{port}", len(nodes))
        yield f"127.0.0.1:{port}", nodes[1]
    finally:
        for node in reversed(nodes):
            node.kill()
        shutil.rmtree(temp, ignore_errors=True)


def test_a_run_on_three_nodes_survives_losing_a_worker_node_mid_iteration(
    three_nodes: tuple[str, RayNode], tmp_path: Path
) -> None:
    address, worker = three_nodes
    config = tiny_config(iterations=3)
    reference_url = f"sqlite:///{tmp_path / 'reference.db'}"
    assert drive_inline(reference_url, config, tmp_path / "ref") == (1, "done")

    config_file = tmp_path / "tiny.toml"
    config_file.write_text(config_to_toml(config, preset="smoke"))
    db = tmp_path / "minsub.db"
    launch = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "launch",
            "--config",
            str(config_file),
            "--address",
            address,
            "--workers",
            "3",
            "--db",
            str(db),
            "--storage",
            str(tmp_path / "runs"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        nodes: set[str] = set()
        training = 0
        deadline = time.monotonic() + 300
        while (len(nodes) < 3 or not training) and time.monotonic() < deadline:
            assert launch.poll() is None, "the run ended before the kill"
            time.sleep(0.5)
            if db.exists():
                with sqlite3.connect(db) as conn, contextlib.suppress(sqlite3.OperationalError):
                    # the file exists a moment before its migrations have made the tables
                    nodes = {row[0] for row in conn.execute(DONE_NODES)}
                    training = conn.execute(CANDIDATES_TRAINING).fetchone()[0]
        assert len(nodes) == 3, "every node ran tasks before the kill"
        assert training, "the kill comes while candidates train"
        worker.kill()
        killed_at = utcnow()
        out, err = launch.communicate(timeout=600)
    finally:
        if launch.poll() is None:
            launch.kill()
    assert launch.returncode == 0, out + err
    assert final_state(f"sqlite:///{db}", 1) == final_state(reference_url, 1)
    with sqlite3.connect(db) as conn:
        unplaced = conn.execute("SELECT count(*) FROM jobs WHERE host IS NULL OR node_id IS NULL")
        assert unplaced.fetchone() == (0,)
        # The tasks started after the kill ran on the two nodes left (the lost one's among them).
        after = {row[0] for row in conn.execute(NODES_AFTER, (killed_at.isoformat(" "),))}
    assert after and after < nodes
