"""The Ray backend on a real two-node Ray cluster on 127.0.0.1 (ray.cluster_utils.Cluster: a head with
one CPU and a second node with two): a small WC1 campaign whose cases land on both nodes, artifacts
back in the driver's directory, the node of each case in the table, and the same figures as the local
backend; and a short WC2 case (full SITL sessions on a Ray worker) whose truth trace and metrics are
bit-identical to a local run's.

The cluster and the driver run in a child process: Ray's own processes and threads are that child's,
and all of them are gone when it ends."""

from __future__ import annotations

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from tests.support import arrow_pools
from tests.support.campaign_specs import short_wc1, short_wc2

arrow_pools.start()

# Runs each (campaign file, output directory) pair of its arguments on one cluster, one campaign after
# the other; prints "cases failed" per campaign.
_DRIVER = """
import sys
from pathlib import Path
from ray.cluster_utils import Cluster
from atdm_sitl.campaign.ray_backend import RayBackend
from atdm_sitl.campaign.runner import run_campaign
from atdm_sitl.campaign.spec import load_campaign

cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
cluster.add_node(num_cpus=2)  # a WC2 case asks for 2 CPUs on one node (ray_backend.CPUS_OF_KIND)
cluster.wait_for_nodes()
try:
    args = sys.argv[1:]
    for spec, out in zip(args[::2], args[1::2]):
        outcome = run_campaign(load_campaign(spec), Path(out), RayBackend(cluster.address), limit=4)
        print(outcome.cases, outcome.failed, flush=True)
finally:
    cluster.shutdown()
"""


@pytest.fixture(scope="module")
def ray_campaigns(tmp_path_factory):
    """WC1 (4 cases) and WC2 (1 case) run on one two-node cluster: {kind: (spec, out)}."""
    root = tmp_path_factory.mktemp("ray")
    runs = {}
    for kind, text in (("wc1", short_wc1("wc1-ray", deadline_s=600, link_com=True)), ("wc2", short_wc2("wc2-ray", 5))):
        spec = root / f"{kind}.toml"
        spec.write_text(text)
        runs[kind] = (spec, root / f"out-{kind}")
    argv = [str(p) for pair in runs.values() for p in pair]
    proc = subprocess.run([sys.executable, "-c", _DRIVER, *argv], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-4:] == ["4", "0", "1", "0"]
    return runs


def test_cases_land_on_both_nodes_of_a_two_node_cluster(ray_campaigns, tmp_path):
    spec, out = ray_campaigns["wc1"]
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


def test_a_wc2_case_flies_the_same_truth_on_a_ray_worker_as_locally(ray_campaigns, tmp_path):
    pytest.importorskip("mavsdk.asyncio")
    from atdm_sitl.campaign.design import expand
    from atdm_sitl.campaign.jobs import run_case
    from atdm_sitl.campaign.spec import load_campaign

    spec, out = ray_campaigns["wc2"]
    (ray_row,) = pq.read_table(out / "results.parquet").to_pylist()
    assert ray_row["status"] == "ok", ray_row["reason"]
    (case,) = expand(load_campaign(spec))
    local = run_case(case, tmp_path / "local")
    assert local.status == "ok", local.reason
    assert local.trace_sha256 == ray_row["trace_sha256"] and len(local.trace_sha256) == 64
    for name, value in local.metrics.items():
        assert ray_row[name] == value, name  # bit-identical metrics, through parquet's float64
