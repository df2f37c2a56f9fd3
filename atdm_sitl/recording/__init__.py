"""Rerun recordings of the coupled flight: the flight recorder, the viewer process, review.

Entry points: :class:`~atdm_sitl.recording.recorder.FlightRecorder` (contract in its module docstring),
:func:`~atdm_sitl.recording.run.record_plant_run` (the plant alone), and
:func:`~atdm_sitl.recording.review.review` behind ``atdm-sitl review``.
"""
