"""The autopilot's clock, as seen from the camera/world process (pure, no clock read here).

An external autopilot may run faster than real time (SITL speed-up: ArduPilot's
``sim_vehicle.py --speedup N``, PX4's ``PX4_SIM_SPEED_FACTOR``). The scenario must follow the
*vehicle's* time, or people would walk N times too slowly in the vehicle's world. Two pieces:

* :class:`BootTime` turns the 32-bit ``time_boot_ms`` of the messages into seconds that never
  wrap (it overflows after 49.7 days) and notices a reboot (time jumping back by more than
  ``reboot_jump_s``).
* :class:`ClockFit` fits ``autopilot_s ≈ offset + rate · local_s`` by least squares over a
  sliding window of samples (message time vs. local receive time, TIMESYNC round trips,
  SYSTEM_TIME). ``rate`` is the speed-up the autopilot actually ran at; the fit also predicts
  the autopilot's time between messages (the simulated gimbal is stepped with it).

Frames are stamped with the autopilot time of the attitude sample they are rendered from, so
the scenario time of a frame never depends on the fit, only on the autopilot's own clock.
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["BootTime", "ClockFit", "timesync_sample"]

_WRAP_MS = 1 << 32


class BootTime:
    """Unwraps ``time_boot_ms`` (uint32) into monotonic seconds since the autopilot's boot.

    Parameters
    ----------
    reboot_jump_s : float
        A sample this far (s) behind the latest one means the autopilot restarted:
        :attr:`reboots` counts it and the time restarts from that sample.
    """

    def __init__(self, reboot_jump_s: float = 10.0) -> None:
        if not reboot_jump_s > 0:
            raise ValueError(f"reboot_jump_s must be > 0, got {reboot_jump_s!r}")
        self._jump_ms = reboot_jump_s * 1000.0
        self._wraps = 0
        self._last_ms: int | None = None
        self.reboots = 0
        self.latest_s: float | None = None

    def seconds(self, time_boot_ms: int) -> float:
        """Seconds since boot for a message's ``time_boot_ms`` (older samples are allowed:
        messages of different kinds arrive slightly out of order)."""
        ms = int(time_boot_ms) & 0xFFFFFFFF
        rebooted = False
        if self._last_ms is None:
            self._last_ms = ms
        elif ms < self._last_ms:
            back = self._last_ms - ms
            if back > _WRAP_MS / 2:  # crossed 2^32 ms
                self._wraps += 1
                self._last_ms = ms
            elif back > self._jump_ms:  # went back a lot: a reboot
                self.reboots += 1
                self._wraps = 0
                self._last_ms = ms
                rebooted = True
        elif ms - self._last_ms > _WRAP_MS / 2:
            # a late sample from before a wrap we have already counted
            return ((self._wraps - 1) * _WRAP_MS + ms) / 1000.0
        else:
            self._last_ms = ms
        t = (self._wraps * _WRAP_MS + ms) / 1000.0
        if rebooted or self.latest_s is None or t > self.latest_s:
            self.latest_s = t
        return t


def timesync_sample(ts1_ns: int, tc1_ns: int, receive_local_s: float) -> tuple[float, float]:
    """(local s, autopilot s) from a TIMESYNC reply: the autopilot's time ``tc1`` was taken
    half-way through the round trip that our ``ts1`` (local ns when sent) started."""
    sent_s = ts1_ns * 1e-9
    return 0.5 * (sent_s + receive_local_s), tc1_ns * 1e-9


class ClockFit:
    """Least-squares fit ``autopilot_s = offset + rate · local_s`` over the last samples.

    Parameters
    ----------
    window_s : float
        Samples older than this (local seconds) are dropped (default 20 s), so a speed-up
        changed at run time (ArduPilot's ``SIM_SPEEDUP``) is followed.
    max_samples : int
        Cap on the samples kept.
    """

    def __init__(self, window_s: float = 20.0, max_samples: int = 2000) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.window_s = float(window_s)
        self._samples: deque[tuple[float, float]] = deque(maxlen=int(max_samples))

    def add(self, local_s: float, autopilot_s: float) -> None:
        """One pair of simultaneous times (non-finite pairs are ignored)."""
        if not (math.isfinite(local_s) and math.isfinite(autopilot_s)):
            return
        self._samples.append((float(local_s), float(autopilot_s)))
        while self._samples and self._samples[0][0] < local_s - self.window_s:
            self._samples.popleft()

    def reset(self) -> None:
        self._samples.clear()

    def __len__(self) -> int:
        return len(self._samples)

    def _fit(self) -> tuple[float, float] | None:
        n = len(self._samples)
        if n == 0:
            return None
        xs = [s[0] for s in self._samples]
        ys = [s[1] for s in self._samples]
        mx, my = sum(xs) / n, sum(ys) / n
        sxx = sum((x - mx) ** 2 for x in xs)
        if n < 2 or sxx < 1e-6:
            return my - mx, 1.0  # one instant only: assume real time
        rate = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx
        return my - rate * mx, rate

    @property
    def rate(self) -> float | None:
        """Autopilot seconds per local second (the speed-up); None without samples."""
        fit = self._fit()
        return None if fit is None else fit[1]

    @property
    def span_s(self) -> float:
        """Local seconds covered by the samples kept."""
        return self._samples[-1][0] - self._samples[0][0] if len(self._samples) > 1 else 0.0

    def autopilot_time(self, local_s: float) -> float | None:
        """The autopilot's time at ``local_s`` predicted by the fit (None without samples)."""
        fit = self._fit()
        return None if fit is None else fit[0] + fit[1] * float(local_s)
