"""The embedded autopilot: a PX4-like flight stack that flies the plant over the PX4 HIL link.

Layers (one module per concept): ``interfaces`` (the typed seams), ``hil_client`` (TCP to the
plant, like PX4), ``estimation/`` and ``control/`` (state estimate, control cascade), ``commander`` and
``navigator`` (modes, arming, missions), ``mission``/``params``/``px4_modes`` (pure protocol state),
``ground_link`` (MAVLink toward MAVSDK / ground stations, wall clock, own thread) and ``app`` (the
process main loop).
"""
