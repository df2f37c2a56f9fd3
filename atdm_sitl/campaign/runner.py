"""Running a campaign: its cases through a backend, into one directory and one results table.

Layout of ``--out DIR``::

    campaign.json           the campaign (name, source, kinds) and every case run (id, kind, factors)
    cases/<case_id>/        one directory per case (atdm_sitl/campaign/jobs.py)
    results.csv             one row per case: case_id, kind, repeat, the factors, status, reason,
    results.parquet         step (where a failed case failed), node, wall_s, sim_time_s,
                            trace_sha256, then the metrics (NaN where a case has none)

``--resume`` keeps every case whose result.json says ``ok`` and runs the others again; without it a
case's directory is cleared before it runs.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from atdm_sitl.campaign.backends import CaseTask, LocalBackend
from atdm_sitl.campaign.design import Case, expand, varied_factors
from atdm_sitl.campaign.jobs import CaseResult, read_result
from atdm_sitl.campaign.spec import CampaignSpec

_FIXED_COLUMNS = ("status", "reason", "step", "node", "wall_s", "sim_time_s", "trace_sha256")


@dataclass(frozen=True, slots=True)
class CampaignProgress:
    total: int
    done: int
    failed: int
    running: int
    eta_s: float  # NaN until a case has finished


@dataclass(frozen=True, slots=True)
class CampaignOutcome:
    out_dir: Path
    cases: int
    failed: int
    skipped: int  # already complete (--resume)
    wall_s: float
    tables: tuple[Path, ...]


def case_dir(out_dir: Path, case: Case) -> Path:
    return Path(out_dir) / "cases" / case.case_id


def table_rows(cases: list[Case], results: dict[str, CaseResult]) -> list[dict]:
    """One flat row per case that has a result, in campaign order; every row has every column."""
    metric_names: list[str] = []
    for result in results.values():
        metric_names += [k for k in result.metrics if k not in metric_names]
    rows = []
    for c in cases:
        r = results.get(c.case_id)
        if r is None:
            continue
        row = {"case_id": c.case_id, "kind": c.kind, "repeat": c.repeat, **c.factors}
        row |= {k: getattr(r, k) for k in _FIXED_COLUMNS}
        row |= {k: float(r.metrics.get(k, math.nan)) for k in metric_names}
        rows.append(row)
    return rows


def write_tables(rows: list[dict], out_dir: Path) -> tuple[Path, ...]:
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    csv_path, pq_path = out_dir / "results.csv", out_dir / "results.parquet"
    columns = list(rows[0]) if rows else ["case_id", "kind", "repeat", *_FIXED_COLUMNS]
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    pq.write_table(pa.Table.from_pylist(rows) if rows else pa.table({c: [] for c in columns}), pq_path)
    return csv_path, pq_path


def run_campaign(
    spec: CampaignSpec,
    out_dir: Path,
    backend=None,
    *,
    limit: int | None = None,
    resume: bool = False,
    progress: Callable[[CampaignProgress], None] | None = None,
) -> CampaignOutcome:
    """Run the campaign's cases (the first ``limit`` of them) and write the results tables."""
    backend = backend or LocalBackend()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = expand(spec)[:limit] if limit is not None else expand(spec)
    doc = {
        "name": spec.name,
        "source": spec.source,
        "kinds": list(spec.kinds),
        "varied": varied_factors(cases),
        "sampled": spec.sampled(),
        "cases": [c.to_json() for c in cases],
    }
    (out_dir / "campaign.json").write_text(json.dumps(doc, indent=2) + "\n")
    results: dict[str, CaseResult] = {}
    todo = []
    for c in cases:
        d = case_dir(out_dir, c)
        prior = read_result(d) if resume else None
        if prior is not None and prior.status == "ok":
            results[c.case_id] = prior
            continue
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        todo.append(CaseTask(c, d, spec.deadline_s, spec.record))
    skipped = len(results)
    t0 = time.monotonic()
    done = failed = 0

    def report() -> None:
        if progress is None:
            return
        elapsed = time.monotonic() - t0
        eta = elapsed / done * (len(todo) - done) if done else math.nan
        jobs = getattr(backend, "jobs", 1)  # the Ray backend knows its cluster's size only once it runs
        progress(CampaignProgress(len(todo), done, failed, min(jobs, len(todo) - done), eta))

    report()
    for result in backend.run(todo):
        results[result.case_id] = result
        done += 1
        failed += result.status != "ok"
        report()
    tables = write_tables(table_rows(cases, results), out_dir)
    total_failed = sum(r.status != "ok" for r in results.values())
    return CampaignOutcome(out_dir, len(cases), total_failed, skipped, time.monotonic() - t0, tables)


class ProgressDisplay:
    """Cases done, failed, running and the ETA, as a rich progress bar on a terminal (nothing elsewhere)."""

    def __init__(self, title: str, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self._progress: Any = None  # a rich Progress on a terminal
        self._task: Any = None
        self.title = title

    def __enter__(self) -> ProgressDisplay:
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[detail]}"),
                TimeElapsedColumn(),
                console=Console(file=self.stream),
            )
            self._progress.start()
        return self

    def __call__(self, p: CampaignProgress) -> None:
        if self._progress is None:
            return
        eta = "ETA --" if math.isnan(p.eta_s) else f"ETA {p.eta_s:.0f} s"
        detail = f"failed {p.failed}, running {p.running}, {eta}"
        if self._task is None:
            self._task = self._progress.add_task(self.title, total=p.total, detail=detail)
        self._progress.update(self._task, completed=p.done, detail=detail)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
