"""A fake autopilot with PX4 and ArduPilot personalities, speaking MAVLink 2, driving the
simulator's kinematic multicopter and gimbal (lock-step: time is always passed in).

>>> from sim.autopilot import FakeAutopilot, memory_pair
>>> ours, theirs = memory_pair()
>>> ap = FakeAutopilot("px4", transport=theirs)
>>> ap.poll(0.0)
>>> len(ours.receive()) > 0
True
"""

from sim.autopilot.core import AutopilotConfig, FakeAutopilot, ReceivedStatusText, SimulatedPilot
from sim.autopilot.gimbal_manager import GIMBAL_DEVICE_ID, GimbalManager
from sim.autopilot.personality import (
    ArduPilotPersonality,
    Personality,
    Px4Personality,
    personality_by_name,
)
from sim.autopilot.transport import MemoryTransport, UdpTransport, memory_pair

__all__ = [
    "GIMBAL_DEVICE_ID",
    "ArduPilotPersonality",
    "AutopilotConfig",
    "FakeAutopilot",
    "GimbalManager",
    "MemoryTransport",
    "Personality",
    "Px4Personality",
    "ReceivedStatusText",
    "SimulatedPilot",
    "UdpTransport",
    "memory_pair",
    "personality_by_name",
]
