"""offboardd: fly a PX4 multicopter from a companion computer.

Architecture at a glance:
- ``daemon.control``  the pure control law (no I/O, no asyncio, no mavsdk).
- ``daemon.vehicle``  the only boundary to MAVSDK.
- ``daemon.service``  the asyncio daemon: control task, watchdog, supervisor, socket.
- ``daemon.sim``      the built-in simulated PX4 quadrotor (real MAVLink over UDP).
- ``daemon.config``   YAML profiles parsed once into frozen dataclasses.
"""

__version__ = "0.1.0"
