"""A campaign's grouped statistics: per group of cases, each metric's mean with its 95 % interval and
the success rate with Wilson's (:mod:`.stats`), and PNG plots comparing the groups.

A group is the cases that share every varied factor except ``seed`` and the factors a random design
draws from ranges (a pose's jitter): those are the samples a mean is taken over, as is the repeat
index. The report reads what the runner wrote (``campaign.json`` and each
case's ``result.json``), so it also reports a campaign that is still running or was cut short.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs import CaseResult, read_result
from atdm_sitl.campaign.stats import mean_interval, wilson_interval
from atdm_sitl.errors import UsageError

#: Factors that are samples, not groups.
_SAMPLE_FACTORS = ("seed",)


@dataclass(frozen=True, slots=True)
class Group:
    factors: dict
    n: int
    successes: int
    metrics: dict[str, list[float]]  # metric -> the values of the group's successful cases
    #: failure class (the failing step) -> the reasons of the group's failed cases, in campaign order
    failures: dict[str, list[str]]


def failure_class(result: CaseResult) -> str:
    """What a failed case is counted under: the step it failed at (a mission's step, ``outcome``), else
    the kind of failure (``deadline``, ``worker died``, the exception's type)."""
    if result.step:
        return result.step
    if result.reason.startswith("deadline:"):
        return "deadline"
    if result.reason.startswith("worker process died"):
        return "worker died"
    return result.reason.split(":", 1)[0] or "unknown"


def _load(out_dir: Path) -> tuple[dict, list[tuple[Case, CaseResult]]]:
    path = Path(out_dir) / "campaign.json"
    if not path.is_file():
        raise UsageError(f"{out_dir}: not a campaign directory (no campaign.json)")
    doc = json.loads(path.read_text())
    pairs = []
    for c in doc["cases"]:
        case = Case(c["kind"], c["factors"], c["repeat"], c["case_id"])
        result = read_result(Path(out_dir) / "cases" / case.case_id)
        if result is not None:
            pairs.append((case, result))
    return doc, pairs


def groups(doc: dict, pairs: list[tuple[Case, CaseResult]]) -> list[Group]:
    samples = set(_SAMPLE_FACTORS) | set(doc.get("sampled", ()))
    keys = [k for k in doc["varied"] if k not in samples]
    out: dict[tuple, Group] = {}
    for case, result in pairs:
        values = {k: (case.kind if k == "kind" else case.factors[k]) for k in keys}
        if "kind" not in values:
            values = {"kind": case.kind, **values}
        key = tuple(values.items())
        g = out.setdefault(key, Group(values, 0, 0, {}, {}))
        ok = result.status == "ok"
        g = Group(g.factors, g.n + 1, g.successes + ok, g.metrics, g.failures)
        if ok:
            for name, v in result.metrics.items():
                g.metrics.setdefault(name, []).append(v)
        else:
            g.failures.setdefault(failure_class(result), []).append(result.reason)
        out[key] = g
    return list(out.values())


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def report_json(out_dir: Path) -> dict:
    """``{"cases": N, "failed": k, "groups": [{"factors", "n", "success_rate", "success_ci95",
    "metrics": {NAME: {"mean", "ci95"}}}]}`` (a figure that cannot be estimated is null); a group with
    failed cases also has ``"failures": [{"step", "n", "reasons"}]``, per failure class, most frequent
    first, with the distinct reasons of its cases."""
    doc, pairs = _load(out_dir)
    out = []
    for g in groups(doc, pairs):
        rate = wilson_interval(g.successes, g.n)
        metrics = {}
        for name, values in g.metrics.items():
            iv = mean_interval(values)
            metrics[name] = {"mean": _num(iv.estimate), "ci95": [_num(iv.low), _num(iv.high)]}
        entry = {
            "factors": g.factors,
            "n": g.n,
            "success_rate": _num(rate.estimate),
            "success_ci95": [_num(rate.low), _num(rate.high)],
            "metrics": metrics,
        }
        if g.failures:  # only where there are any: a group without failures keeps the plain shape
            entry["failures"] = [
                {"step": step, "n": len(reasons), "reasons": list(dict.fromkeys(reasons))}
                for step, reasons in sorted(g.failures.items(), key=lambda kv: -len(kv[1]))
            ]
        out.append(entry)
    return {"cases": len(pairs), "failed": sum(r.status != "ok" for _, r in pairs), "groups": out}


def group_label(factors: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in factors.items())


def write_plots(report: dict, out_dir: Path) -> list[Path]:
    """One PNG per metric: each group's mean with its 95 % interval (needs the ``plots`` extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir = Path(out_dir) / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    for g in report["groups"]:
        names += [k for k in g["metrics"] if k not in names]
    paths = []
    labels = [group_label(g["factors"]) for g in report["groups"]]
    for name in names:
        fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(labels) + 2), 3.5))
        for i, g in enumerate(report["groups"]):
            m = g["metrics"].get(name)
            if m is None or m["mean"] is None:
                continue
            lo, hi = (m["mean"] if v is None else v for v in m["ci95"])
            ax.errorbar([i], [m["mean"]], yerr=[[m["mean"] - lo], [hi - m["mean"]]], fmt="o", capsize=4)
        ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right", fontsize=7)
        ax.set_ylabel(name)
        ax.set_title(f"{name}: mean and 95 % interval per group")
        fig.tight_layout()
        path = plot_dir / f"{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
