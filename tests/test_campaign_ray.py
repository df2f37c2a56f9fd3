"""The Ray backend on a real two-node Ray cluster on 127.0.0.1 (ray.cluster_utils.Cluster: a head and a
second node): a small WC1 campaign whose cases land on both nodes, artifacts back in the driver's
directory, the node of each case in the table, and the same figures as the local backend.

The cluster and the driver run in a child process: Ray's own processes and threads are that child's,
and all of them are gone when it ends."""

from __future__ import annotations

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from tests.support import arrow_pools

arrow_pools.start()

WC1 = """
name = "wc1-ray"
kind = "wc1"
deadline_s = 600
[factors]
duration_s = 1.0
[design]
type = "grid"
[design.values]
gravity = ["rest", "inertial", "total"]
link_com = ["midpoint", "origin"]
"""

_DRIVER = """
import sys
from pathlib import Path
from ray.cluster_utils import Cluster
from atdm_sitl.campaign.ray_backend import RayBackend
from atdm_sitl.campaign.runner import run_campaign
from atdm_sitl.campaign.spec import load_campaign

cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
cluster.add_node(num_cpus=1)
cluster.wait_for_nodes()
try:
    outcome = run_campaign(load_campaign(sys.argv[1]), Path(sys.argv[2]), RayBackend(cluster.address), limit=4)
    print(outcome.cases, outcome.failed, flush=True)
finally:
    cluster.shutdown()
"""


def test_cases_land_on_both_nodes_of_a_two_node_cluster(tmp_path):
    spec = tmp_path / "wc1.toml"
    spec.write_text(WC1)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER, str(spec), str(out)], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-2:] == ["4", "0"]
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    nodes = {r["node"] for r in rows}
    assert len(nodes) == 2, nodes  # host:node-id, one per Ray node
    for r in rows:
        d = out / "cases" / r["case_id"]
        assert json.loads((d / "result.json").read_text())["node"] == r["node"]
        summary = json.loads((d / "summary.json").read_text())  # the artifacts came back to the driver
        assert summary["ratio"]["force"]["rmsv"] == pytest.approx(r["force_ratio_rmsv"])
    # WC1 is deterministic: the first case's trace equals a local run's (test_campaign_run runs it).
    from atdm_sitl.campaign.design import expand
    from atdm_sitl.campaign.jobs import run_case
    from atdm_sitl.campaign.spec import load_campaign

    first = expand(load_campaign(spec))[0]
    local = run_case(first, tmp_path / "local")
    ray_row = next(r for r in rows if r["case_id"] == first.case_id)
    assert local.trace_sha256 == ray_row["trace_sha256"]
    assert local.metrics["force_ratio_rmsv"] == ray_row["force_ratio_rmsv"]
