"""The arm on the vehicle: the finger tips in the body (FRD) and the world (NED), and the inverse.

MD-H frame 0 (the mount) sits at ``arm.mount_position_m`` in the body's FLU frame with the rotation
``arm.mount_rotation()``; the finger tips are :data:`TIP_IN_FRAME7_M` in frame 7. ``vehicle_ned_m``
is the vehicle's centre of mass in a local NED frame, ``r_ned_frd`` its attitude (body FRD -> NED).
The chain itself is :mod:`atdm_sitl.arm.kinematics`.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.arm import kinematics
from atdm_sitl.frames import FLIP_YZ
from atdm_sitl.rotations import yaw_matrix

#: Finger length beyond frame 7 (m): our choice for a small parallel gripper (the MJCF model's
#: gripper is built with it; its ``end_effector`` site, the finger tips, is this far along z7).
GRIPPER_LENGTH_M = 0.08
#: The finger tips in MD-H frame 7.
TIP_IN_FRAME7_M = np.array([0.0, 0.0, GRIPPER_LENGTH_M])
#: The MJCF model's hand (plant/mjcf.py's gripper): the pads span 0..0.05 m above the tips, the palm
#: starts PALM_ABOVE_TIPS_M above them, and a closed finger's pad face sits PAD_FACE_AT_CLOSED_M from
#: the hand's centre line (finger at +-6 mm, pad 0..8 mm out).
PALM_ABOVE_TIPS_M = 0.06
PAD_FACE_AT_CLOSED_M = 0.006


class MountedArm:
    """Finger tips from joint angles and vehicle pose, and joint angles for a tip target.

    ``lower_rad``/``upper_rad``: the IK's range of th1..th4 (default the vehicle file's joint limits;
    a caller may narrow them). ``posture_rad``: the posture the IK's posture term pulls towards (and
    the pose :meth:`hover_point_ned` places). ``lateral_weight``: the IK's weight of the error along
    z0 (:func:`atdm_sitl.arm.kinematics.solve_position`).
    """

    def __init__(
        self,
        vehicle,
        *,
        posture_rad: np.ndarray,
        lower_rad: np.ndarray | None = None,
        upper_rad: np.ndarray | None = None,
        lateral_weight: float = 1.0,
    ) -> None:
        arm = vehicle.arm
        self.arm = arm
        self.lower = np.array(arm.joints.lower_rad if lower_rad is None else lower_rad, dtype=float)
        self.upper = np.array(arm.joints.upper_rad if upper_rad is None else upper_rad, dtype=float)
        self.posture_rad = np.array(posture_rad, dtype=float)
        self.lateral_weight = lateral_weight
        self.mount_frd = FLIP_YZ @ np.asarray(arm.mount_position_m, dtype=float)
        self.r_frd_0 = FLIP_YZ @ arm.mount_rotation()

    def tip_in_frame0(self, th: np.ndarray) -> np.ndarray:
        return kinematics.point_position(self.arm, th, TIP_IN_FRAME7_M)

    def tip_body_frd(self, th: np.ndarray) -> np.ndarray:
        return self.mount_frd + self.r_frd_0 @ self.tip_in_frame0(th)

    def tip_ned(self, th: np.ndarray, vehicle_ned_m: np.ndarray, r_ned_frd: np.ndarray) -> np.ndarray:
        return np.asarray(vehicle_ned_m) + r_ned_frd @ self.tip_body_frd(th)

    def solve(
        self,
        target_ned_m: np.ndarray,
        vehicle_ned_m: np.ndarray,
        r_ned_frd: np.ndarray,
        seed_rad: np.ndarray,
        *,
        iterations: int = 30,
        damping: float = 0.03,
        posture: float = 0.01,
        tolerance_m: float = 1e-4,
    ) -> tuple[np.ndarray, float]:
        """Joint angles (th1..th4, within the IK's range) putting the tips on ``target_ned_m``, and
        the residual (m): :func:`~atdm_sitl.arm.kinematics.solve_position` on the target in frame 0."""
        r_0_ned = (r_ned_frd @ self.r_frd_0).T
        target_0 = r_0_ned @ (np.asarray(target_ned_m) - np.asarray(vehicle_ned_m) - r_ned_frd @ self.mount_frd)
        return kinematics.solve_position(
            self.arm,
            target_0,
            seed_rad,
            point_m=TIP_IN_FRAME7_M,
            lower_rad=self.lower,
            upper_rad=self.upper,
            posture_rad=self.posture_rad,
            iterations=iterations,
            damping=damping,
            posture=posture,
            lateral_weight=self.lateral_weight,
            tolerance_m=tolerance_m,
        )

    def hover_point_ned(self, tip_target_ned_m: np.ndarray, yaw_rad: float) -> np.ndarray:
        """Where to hover (level, heading ``yaw_rad``) so the posture puts the tips on the target."""
        return np.asarray(tip_target_ned_m) - yaw_matrix(yaw_rad) @ self.tip_body_frd(self.posture_rad)

    def hand_tilt_rad(self, th: np.ndarray) -> float:
        """How far (rad) the hand's axis (z7, mount to tips) is from the body's down axis at these joint
        angles: the tilt of a held object's vertical on a level vehicle (the object turns with the hand,
        measured: the box's tilt equals the hand's to 0.1 deg while held)."""
        z7 = self.r_frd_0 @ kinematics.forward(self.arm, th)[:3, 2]
        return math.acos(max(-1.0, min(1.0, float(z7[2]) / float(np.linalg.norm(z7)))))
