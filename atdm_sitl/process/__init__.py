"""Child processes, started and stopped one way: the bottom layer, importing nothing of the simulator."""
