"""The ATDM arm's geometry, one concept per module, shared by the plant, the CAN layer, the design
tools and the missions.

- :mod:`.kinematics` — the MD-H chain: forward kinematics, its Jacobian, and the position-only
  inverse kinematics (damped least squares) in the mount frame.
- :mod:`.mounted` — the arm on the vehicle: the finger tips in body FRD and world NED, and the IK
  for a target in the world.
- :mod:`.tendon_geometry` — joint angles <-> cable path changes <-> capstan angles of the tendon
  transmission (numba-compatible: the plant's per-step kernel compiles these very functions).
- :mod:`.transmission` — joint space <-> actuator space: the capstans plus the gripper, the elbow's
  motor-zero shift, the Jacobian and the reachable range; the cables' stiffness.

A low layer: it imports only the vehicle configuration and the rotation and frame modules, never the
plant, the simulator, the CAN layer, the autopilot or the missions.
"""
