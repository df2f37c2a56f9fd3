"""MAVLink: a pure codec (pymavlink's generated dialect, no mavutil) and the transports that use it."""
