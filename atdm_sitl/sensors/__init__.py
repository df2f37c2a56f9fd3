"""Sensor models in simulation time: IMU, magnetometer, barometer, GPS.

A sensor is a read function of the plant's ground truth (:class:`atdm_sitl.plant.state.VehicleTruth`),
a rate, a delay and a noise model (dm_control's split). Every noise source draws from a seeded
``numpy.random.Generator`` handed in by the caller; nothing here reads a wall clock.
"""
