"""MAVSDK 4 mission scripts (native asyncio API), importable: each module has an async ``fly(...)``,
a blocking ``run(...)`` and returns a typed result. ``tools/`` wraps them as command-line scripts.

They speak only MAVLink through MAVSDK, so they fly the embedded autopilot and real PX4 alike.
Every wait has a timeout (:func:`atdm_sitl.missions.common.first_value`).
"""
