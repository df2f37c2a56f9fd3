"""A mission case's figures, from the simulation's truth (:class:`atdm_sitl.sim.truth_log.TruthLog`
arrays), never from what the script believed. Pure: arrays in, numbers out.

Positions are NED relative to where the vehicle stood at the start (home); altitude is the climb of
the vehicle's body above that. Definitions:

- ``landing_error_m``: horizontal distance of the vehicle's final position from home.
- grasp ``pick_error_m``: horizontal distance between the finger pads' midpoint and the box's centre
  when the box first rises 1 cm off its pedestal (how centred the hand closed on it);
  ``place_error_m``: horizontal distance of the box's final centre from the place point;
  ``held``: 1 when the box was carried (more than 1 m from both pedestals and 0.3 m above the ground,
  as tests/test_aerial_grasp.py judges it); ``peak_tilt_deg`` and ``peak_excursion_m`` while the arm
  moves in flight (a joint rate above :data:`ARM_MOVING_RAD_S`, the body :data:`AIRBORNE_M` up): the
  body's largest tilt from level, and its
  largest distance from the centred :data:`RUNNING_MEAN_S` running mean of its own position (the
  mission's commanded moves, straight at the autopilot's pace, stay in that mean; the arm's
  disturbance does not).
- missions ``waypoint_error_*_m``: per waypoint, the closest the true path came to it (3-D), then
  the mean and the largest over the waypoints.
- hover ``hover_position_rms_m``/``hover_position_max_m``: the body's distance from its mean position
  over the hold (the samples within 0.3 m of the target altitude, the first 2 s left out), and
  ``hover_tilt_max_deg``.
"""

from __future__ import annotations

import math

import numpy as np

#: A joint rate above this (rad/s, any joint) counts as "the arm moves": the drives' hold jitter stays
#: well below it, the slowest of the mission's moves (a 3 s unstow) well above.
ARM_MOVING_RAD_S = 0.05
#: Window of the running mean the excursion is measured from (s, centred).
RUNNING_MEAN_S = 2.0
#: In flight: the body this far above where it stood (m); the touch-down's jolt moves the joints too.
AIRBORNE_M = 0.5
#: The box counts as lifted once it is this far above its start (m).
LIFTED_M = 0.01


def tilt_rad(quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle between a body's up axis and the world's, per sample (a quaternion's z-z element)."""
    x, y = quat_wxyz[:, 1], quat_wxyz[:, 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


def landing_error_m(tr: dict[str, np.ndarray]) -> float:
    uav = tr["uav_ned_m"]
    return float(np.hypot(*(uav[-1] - uav[0])[:2]))


def _running_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred mean over n samples (shorter at the ends), per column."""
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    i = np.arange(len(x))
    lo, hi = np.clip(i - n // 2, 0, len(x)), np.clip(i + n // 2 + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def arm_moving(tr: dict[str, np.ndarray]) -> np.ndarray:
    t, q = tr["time_s"], tr["joint_angles_rad"]
    rate = np.zeros(len(t))
    if len(t) > 1:
        rate[1:] = np.max(np.abs(np.diff(q, axis=0)), axis=1) / np.maximum(np.diff(t), 1e-9)
    return rate > ARM_MOVING_RAD_S


def disturbance(tr: dict[str, np.ndarray]) -> dict[str, float]:
    """Peak tilt and position excursion while the arm moves in flight (NaN if it never did)."""
    uav = tr["uav_ned_m"]
    moving = arm_moving(tr) & (uav[0, 2] - uav[:, 2] > AIRBORNE_M)
    if not moving.any():
        return {"peak_tilt_deg": math.nan, "peak_excursion_m": math.nan}
    t = tr["time_s"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    dev = np.linalg.norm(uav - _running_mean(uav, max(1, round(RUNNING_MEAN_S / dt))), axis=1)
    tilt = tilt_rad(tr["uav_quat_wxyz_nwu"])
    return {
        "peak_tilt_deg": math.degrees(float(np.max(tilt[moving]))),
        "peak_excursion_m": float(np.max(dev[moving])),
    }


def grasp_outcome(
    tr: dict[str, np.ndarray], pick_ned_m, place_ned_m, place_tolerance_m: float
) -> tuple[dict[str, float], str | None]:
    """The grasp's figures and, when the truth says the box was not put where it belongs, why."""
    box = tr["object_ned_m"]
    start, place = np.asarray(pick_ned_m, dtype=float), np.asarray(place_ned_m, dtype=float)
    m: dict[str, float] = {"landing_error_m": landing_error_m(tr), **disturbance(tr)}
    lifted = np.flatnonzero(box[0, 2] - box[:, 2] > LIFTED_M)
    if lifted.size:
        i = lifted[0]
        pads = 0.5 * (tr["pad_left_ned_m"][i] + tr["pad_right_ned_m"][i])
        m["pick_error_m"] = float(np.hypot(*(pads - box[i])[:2]))
    else:
        m["pick_error_m"] = math.nan
    away = (np.hypot(*(box - start)[:, :2].T) > 1.0) & (np.hypot(*(box - place)[:, :2].T) > 1.0)
    m["held"] = float(bool(away.any()) and float(np.min(-box[away, 2])) > 0.3)
    m["place_error_m"] = float(np.hypot(*(box[-1] - place)[:2]))
    upright = math.degrees(float(tilt_rad(tr["object_quat_wxyz_nwu"][-1:])[0]))
    m["box_tilt_deg"] = upright
    why = None
    if not m["held"]:
        why = "the box was never carried clear of the pedestals (truth)"
    elif m["place_error_m"] > place_tolerance_m or abs(box[-1, 2] - place[2]) > 0.03:
        why = (
            f"the box ended {m['place_error_m']:.3f} m from the place point and "
            f"{box[-1, 2] - place[2]:+.3f} m below it (truth; tolerance {place_tolerance_m:g} m)"
        )
    elif upright > 30.0:
        why = f"the box ended on the place pedestal tilted {upright:.0f} deg (fallen over; truth)"
    m["success"] = float(why is None)
    return m, why


def waypoint_errors(tr: dict[str, np.ndarray], waypoints_ned_m: np.ndarray) -> dict[str, float]:
    """Closest approach of the true path to each waypoint (NED relative to home), mean and largest."""
    path = tr["uav_ned_m"] - tr["uav_ned_m"][0]
    best = np.array([float(np.min(np.linalg.norm(path - w, axis=1))) for w in np.asarray(waypoints_ned_m)])
    return {"waypoint_error_mean_m": float(best.mean()), "waypoint_error_max_m": float(best.max())}


def hover_figures(tr: dict[str, np.ndarray], altitude_m: float) -> dict[str, float]:
    """The hold at ``altitude_m``: position RMS and largest deviation from its mean, peak tilt."""
    t, uav = tr["time_s"], tr["uav_ned_m"]
    climb = uav[0, 2] - uav[:, 2]
    near = np.flatnonzero(np.abs(climb - altitude_m) < 0.3)
    out = {"altitude_error_m": math.nan, "hover_position_rms_m": math.nan, "hover_position_max_m": math.nan}
    out["hover_tilt_max_deg"] = math.nan
    if near.size == 0:
        return out
    hold = near[(t[near] >= t[near[0]] + 2.0) & (t[near] <= t[near[-1]])]
    if hold.size < 2:
        return out
    p = uav[hold]
    dev = np.linalg.norm(p - p.mean(axis=0), axis=1)
    out["altitude_error_m"] = float(np.mean(climb[hold]) - altitude_m)
    out["hover_position_rms_m"] = float(np.sqrt(np.mean(dev**2)))
    out["hover_position_max_m"] = float(dev.max())
    out["hover_tilt_max_deg"] = math.degrees(float(tilt_rad(tr["uav_quat_wxyz_nwu"][hold]).max()))
    return out
