"""The simulation session: lockstep step order, pacing, arm channel mapping, the flight stacks, the
session itself and its summary."""
