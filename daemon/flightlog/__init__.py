"""Flight logs: ULog files PX4's tools open, plots, and deterministic replay of the control law.

- ``ulog``      ULog writer/reader written from PX4's format spec (no pyulog needed)
- ``schema``    the topics we log and how our types map onto them
- ``recorder``  ``FlightRecorder``: per-tick records off the control loop, rotation
- ``snapshot``  the controller's state as safe JSON, so replay can start mid-flight
- ``reader``    ``load_flight(path)``: a log as typed ticks for replay and plots
- ``replay``    run PositionController over a log and compare with what was flown
- ``plot``      the standard tuning plots (matplotlib, optional)
"""
