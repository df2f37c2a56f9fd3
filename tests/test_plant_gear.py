"""Landing gear: a hexa whose flight stack died falls with its rotors stopped and lands on its feet.

Seeded drops of the real model (arm stowed, held by its drives) from a hover-like state: a few
degrees of tilt, some body rate and drift, climbing or sinking a little, rotors stopped. The gear
(``atdm_sitl.plant.mjcf.GEAR_SOLREF``) must absorb the impact without a rebound that throws the
vehicle over (the stiff default contact tipped it over in most falls from 1 m). ``ATDM_DROP_N``
sets the number of drops per height (8 in CI).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from atdm_sitl.plant.mjcf import resting_height_m
from atdm_sitl.plant.plant import Plant

DROPS = int(os.environ.get("ATDM_DROP_N", "8"))


def _quat_wxyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _tilt_deg(plant: Plant) -> float:
    w, x, y, z = plant.truth().quat_ned_frd
    return math.degrees(math.acos(float(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))))


def _drop(
    plant: Plant, height_m: float, rng: np.random.Generator, climb_m_s: tuple[float, float] = (-0.5, 1.0)
) -> tuple[float, float, float]:
    """One fall from ``height_m`` (feet above the ground), starting with an upward speed drawn from
    ``climb_m_s`` (the default: killed while climbing or sinking a little); returns (final tilt deg,
    rebound m, COM height error at rest m)."""
    plant.reset()
    m, d = plant.model, plant.data
    q0 = m.joint("uav_free").qposadr[0]
    v0 = m.joint("uav_free").dofadr[0]
    rest_z = resting_height_m(plant.vehicle)
    d.qpos[q0 + 2] = rest_z + height_m
    roll, pitch = rng.normal(0.0, math.radians(2.0), 2)
    d.qpos[q0 + 3 : q0 + 7] = _quat_wxyz(roll, pitch, rng.uniform(-math.pi, math.pi))
    d.qvel[v0 : v0 + 2] = rng.normal(0.0, 0.3, 2)
    d.qvel[v0 + 2] = rng.uniform(*climb_m_s)
    d.qvel[v0 + 3 : v0 + 6] = rng.normal(0.0, 0.15, 3)
    plant.set_rotor_commands(np.zeros(6))
    touched_z = None
    rebound = 0.0
    for _ in range(600):  # 3 s in 5 ms slices
        plant.step(5)
        z = float(d.qpos[q0 + 2])
        if touched_z is None and plant.truth().on_ground:
            touched_z = z
        elif touched_z is not None:
            rebound = max(rebound, z - touched_z)
    return _tilt_deg(plant), rebound, float(d.qpos[q0 + 2]) - rest_z


@pytest.mark.parametrize("height_m, min_upright", [(1.0, 1.0), (2.5, 0.85)])
def test_a_fall_with_the_rotors_stopped_lands_on_the_feet(vehicle, height_m, min_upright):
    plant = Plant(vehicle)
    rng = np.random.default_rng(7)
    results = [_drop(plant, height_m, rng) for _ in range(DROPS)]
    tilts = [r[0] for r in results]
    upright = [r for r in results if r[0] < 10.0]
    print(
        f"\nfalls from {height_m} m: upright {len(upright)}/{DROPS}, final tilt deg "
        f"{[round(t) for t in tilts]}, max rebound {max(r[1] for r in results) * 1000:.0f} mm"
    )
    assert len(upright) >= min_upright * DROPS, tilts
    # Standing on its gear again, where it started: the gear's compliance is dynamic only.
    assert all(abs(r[2]) < 0.01 for r in upright), [r[2] for r in upright]
    assert plant.warnings() == {}


def test_a_fall_from_a_low_hover_leaves_the_arm_intact(vehicle):
    """The kill/restart fault test kills its flight stacks in a 0.25 m hover: from there the gear
    must also keep the stowed gripper off the ground hard enough not to snap the elbow cable (the
    stiff default contact broke one in 27 of 30 such falls from 0.2 m)."""
    plant = Plant(vehicle)
    rng = np.random.default_rng(5)
    broken = 0
    for _ in range(DROPS):
        tilt, _, _ = _drop(plant, 0.3, rng, climb_m_s=(-0.1, 0.1))  # from a hover
        assert tilt < 10.0
        broken += any(plant.tendon_state().broken)
    assert broken == 0, f"a cable broke in {broken} of {DROPS} falls from 0.3 m"
