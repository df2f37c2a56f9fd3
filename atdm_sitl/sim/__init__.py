"""The simulation session: lockstep step order, pacing, arm channel mapping, runner and summary."""
