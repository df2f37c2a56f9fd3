"""atdm-sitl: software-in-the-loop simulator for the ATDM aerial tendon-driven manipulator."""

__version__ = "0.1.0"
