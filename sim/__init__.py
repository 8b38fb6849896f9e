"""The built-in simulator: world, multicopter and gimbal kinematics, the pinhole camera
renderer, scenarios, and a fake autopilot with PX4 and ArduPilot personalities.

This package may import ``link`` (message vocabulary only), never ``follow`` or
``tracker``.
"""

__all__: list[str] = []
