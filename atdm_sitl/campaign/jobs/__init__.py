"""A campaign's cases, one function per job kind (``JOBS``), each run as an isolated session in its
own directory.

- :mod:`.case`: what every kind shares: :class:`CaseResult`, :func:`run_case`,
  :func:`run_case_in_worker` (the wall deadline), the case directory's files.
- :mod:`.studies`: WC1, WC2, WC3 (the studies' own functions).
- :mod:`.missions`: the MAVSDK missions (grasp, survey, take-off/land, hover, a user's script): one
  session each, the mission flown from a child process (:mod:`.mission_child`), the outcome judged
  on the simulation's truth (:mod:`.mission_metrics`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs.case import (
    DEADLINE_EXIT_CODE,
    CaseFailure,
    CaseResult,
    JobOutput,
    read_result,
    run_case,
    run_case_in_worker,
    versions,
)
from atdm_sitl.campaign.jobs.missions import MISSION_JOBS
from atdm_sitl.campaign.jobs.studies import _hover_case, run_wc1_case

#: Job kind -> the function that runs one case of it.
JOBS: dict[str, Callable[[Case, Path, bool], JobOutput]] = {
    "wc1": run_wc1_case,
    "wc2": _hover_case("wc2"),
    "wc3": _hover_case("wc3"),
    **MISSION_JOBS,
}

__all__ = [
    "DEADLINE_EXIT_CODE",
    "JOBS",
    "CaseFailure",
    "CaseResult",
    "JobOutput",
    "read_result",
    "run_case",
    "run_case_in_worker",
    "versions",
]
