"""The ``ray`` backend: each case a Ray task on a Ray cluster (``pip install 'atdm-sitl[ray]'``).

A task declares the CPUs its case keeps busy: an embedded-autopilot session polls in lockstep on
two cores (the simulation thread and the autopilot process), a PX4 session likewise, a WC1 case runs
on one. A task runs its case in a fresh directory on its node, packs the directory (tar, gzip) and
returns it with the result; the driver unpacks it into its own ``--out``, so nothing needs a shared
file system. The result's ``node`` is the node's host name and the start of its Ray node id (two
nodes on one host are told apart).

A case past its deadline is cancelled with ``force=True``: Ray kills the worker process, and the
session's children die with it (they are started with a parent-death signal,
:mod:`atdm_sitl.process.supervisor`).
"""

from __future__ import annotations

import io
import json
import math
import socket
import tarfile
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from atdm_sitl.campaign.backends import CaseTask
from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs import CaseResult, run_case

#: CPUs a case keeps busy, by kind (see the module docstring).
CPUS_OF_KIND = {
    "wc1": 1,
    "wc2": 2,
    "wc3": 2,
    # A mission case: the session and its embedded autopilot in lockstep (two cores), the mission's own
    # process mostly waiting on them.
    "grasp": 2,
    "survey": 2,
    "takeoff-land": 2,
    "hover": 2,
    "script": 2,
}


def _case_on_node(case_doc: dict, record: bool) -> tuple[dict, bytes]:
    """Run in a Ray worker: the case in a temporary directory, returned as (result, tar.gz bytes)."""
    import ray

    case = Case(case_doc["kind"], case_doc["factors"], case_doc["repeat"], case_doc["case_id"])
    node = f"{socket.gethostname()}:{ray.get_runtime_context().get_node_id()[:12]}"
    with tempfile.TemporaryDirectory(prefix=f"atdm-case-{case.case_id}-") as tmp:
        d = Path(tmp) / case.case_id
        result = run_case(case, d, record=record)
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(d, arcname=".")
    doc = result.to_json()
    doc["node"] = node
    return doc, buf.getvalue()


def _unpack(blob: bytes, case_dir: Path, result: CaseResult) -> None:
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
        tar.extractall(case_dir, filter="data")
    (case_dir / "result.json").write_text(json.dumps(result.to_json(), indent=2) + "\n")  # with its node


class RayBackend:
    name = "ray"

    def __init__(self, address: str | None = None) -> None:
        """``address``: None starts a Ray instance on this machine; ``auto``, ``HOST:PORT`` or
        ``ray://HOST:PORT`` joins an existing cluster."""
        self.address = address
        self.jobs = 1

    def run(self, tasks: list[CaseTask]) -> Iterator[CaseResult]:
        import ray

        started = not ray.is_initialized()
        if started:
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
        try:
            cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
            self.jobs = max(1, cpus // 2)
            remote = ray.remote(_case_on_node)
            queue = list(reversed(tasks))
            pending: dict = {}  # ref -> (task, wall time submitted)
            while queue or pending:
                # Only as many cases in flight as the cluster has CPUs for: a submitted case starts at
                # once, so its deadline can count from its submission.
                while queue and sum(CPUS_OF_KIND[t.case.kind] for t, _ in pending.values()) < cpus:
                    t = queue.pop()
                    ref = remote.options(
                        num_cpus=min(cpus, CPUS_OF_KIND[t.case.kind]), scheduling_strategy="SPREAD", max_retries=0
                    ).remote(t.case.to_json(), t.record)
                    pending[ref] = (t, time.monotonic())
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in ready:
                    task, _ = pending.pop(ref)
                    yield self._collect(ray, ref, task)
                now = time.monotonic()
                for ref, (task, t0) in list(pending.items()):
                    if now - t0 > task.deadline_s:
                        ray.cancel(ref, force=True)
                        pending.pop(ref)
                        reason = (
                            f"deadline: still running after {task.deadline_s:g} s of wall time (Ray task cancelled)"
                        )
                        yield _failed(task, reason, now - t0)
        finally:
            if started:
                ray.shutdown()

    @staticmethod
    def _collect(ray, ref, task: CaseTask) -> CaseResult:
        try:
            doc, blob = ray.get(ref)
        except Exception as exc:  # the worker died, or Ray could not run the task
            return _failed(task, f"Ray task failed: {type(exc).__name__}: {exc}")
        result = CaseResult.from_json(doc)
        _unpack(blob, task.case_dir, result)
        return result


def _failed(task: CaseTask, reason: str, wall_s: float = math.nan) -> CaseResult:
    result = CaseResult(task.case.case_id, "failed", reason.splitlines()[0][:500], wall_s=wall_s)
    (task.case_dir / "result.json").write_text(json.dumps(result.to_json(), indent=2) + "\n")
    return result
