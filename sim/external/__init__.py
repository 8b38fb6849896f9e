"""Camera and world for an external autopilot (ArduPilot/PX4 SITL, or the fake one in another
process): observe its telemetry, render the scenario from its pose in its own time, serve the
frames as MJPEG over HTTP, write the ground truth and the metrics.

Run it with ``python -m sim.external --help``; the pieces:

* :mod:`sim.external.pose` — pure pose extraction (home frame, world anchor, gimbal angles);
* :mod:`sim.external.clock` — the autopilot's clock (wrap, reboot, speed-up fit);
* :mod:`sim.external.gimbal` — a gimbal simulated from the application's commands;
* :mod:`sim.external.observer` — the sans-I/O MAVLink observer;
* :mod:`sim.external.camera` — rendering at the frame rate, truth records;
* :mod:`sim.external.metrics` — metrics from the truth log;
* :mod:`sim.external.runner` — connections, relay, MJPEG server, run folder.
"""

from sim.external.camera import ExternalCamera, ExternalCameraParams, ExternalFrame, TruthRecord
from sim.external.metrics import FlightLimits, external_metrics, read_truth
from sim.external.observer import OBSERVER_COMPONENT_ID, ObserverConfig, TelemetryObserver
from sim.external.runner import ExternalRun, ExternalRunConfig

__all__ = [
    "OBSERVER_COMPONENT_ID",
    "ExternalCamera",
    "ExternalCameraParams",
    "ExternalFrame",
    "ExternalRun",
    "ExternalRunConfig",
    "FlightLimits",
    "ObserverConfig",
    "TelemetryObserver",
    "TruthRecord",
    "external_metrics",
    "read_truth",
]
