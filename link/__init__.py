"""MAVLink link layer: connection, autopilot flavour and modes, commands, setpoint
streaming, gimbal, telemetry cache, camera-tracking component, signing, tlog.

This package imports nothing from ``follow``, ``tracker`` or ``sim``.
"""

__all__: list[str] = []
