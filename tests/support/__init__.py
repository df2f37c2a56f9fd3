"""Helpers shared by the tests: scripted HIL peers, autopilot harnesses, the CAN simulator process."""
