"""The paper's studies (docs/model.md §8): one module per working condition, shared motion and metrics.

* :mod:`atdm_sitl.studies.motions` — the ONE place that maps the paper's sinusoids onto the four
  independent joint angles (working conditions 1, 2 and 3).
* :mod:`atdm_sitl.studies.disturbance` — the complete analytic coupling model and the paper's formula (docs/model.md §7.1).
* :mod:`atdm_sitl.studies.metrics` — MAV and RMSV.
* :mod:`atdm_sitl.studies.wc1` — working condition 1 (UAV held fixed) and its sweep.

A new working condition adds ``wcN.py`` here and a subcommand in :mod:`atdm_sitl.cli.experiment`.
"""
