"""Device models of the arm's actuators, stepped with the physics, answering their wire protocol.

The plant-independent interface every device model offers (the plant glue calls exactly this):

``step(dt_s, shaft_angle_rad, shaft_velocity_rad_s) -> output_torque_n_m``
    Advance the drive's internal state (current, velocity and position loops, thermal model,
    alarms, watchdogs) by ``dt_s`` of simulation time, given the OUTPUT shaft (after the gearbox,
    i.e. the capstan) angle and rate measured by the plant at the start of the step, and return the
    torque the drive applies to that shaft during the step (N m, output side). The sign convention
    is the plant's: positive torque accelerates positive angle.

``set_load_lost(flag)``
    The plant reports that this actuator's tendon broke or went slack (no load). The device surfaces
    it through its alarm path (a simulator-only bit, documented per device).

Frames/packets are handled by ``handle_request(data)`` (INNFOS) / ``handle_packet(packet)``
(Dynamixel), pure state-machine calls returning the reply bytes or None; :mod:`atdm_sitl.can.nodes`
and :mod:`atdm_sitl.can.ttlbus` put devices on their buses with the right timing.
"""
