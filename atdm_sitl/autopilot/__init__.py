"""The embedded autopilot: a PX4-like flight stack that flies the plant over the PX4 HIL link.

Layers (one module per concept): ``interfaces`` (the typed seams), ``hil_client`` (TCP to the
plant, like PX4), ``estimation/`` and ``control/`` (state estimate, control cascade), ``commander`` and
``navigator`` (arming, modes, missions), ``mission``/``params``/``px4_modes``/``geo`` (pure protocol
state and conversions), ``ground_link`` (MAVLink toward MAVSDK / ground stations, wall clock, own
thread), ``app`` (the process main loop) and ``process`` (the app as a child process for the runner).
"""
