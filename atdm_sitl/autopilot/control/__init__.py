"""Flight control for the embedded autopilot: the PX4-like cascade with hexa allocation and optional
disturbance observers (:class:`Controller`), and its parameters (:data:`PARAMS`)."""

from atdm_sitl.autopilot.control.controller import Controller
from atdm_sitl.autopilot.control.parameters import PARAMS

__all__ = ["PARAMS", "Controller"]
