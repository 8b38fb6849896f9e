"""PX4 and ArduPilot Copter personalities of the fake autopilot.

A personality is the set of rules in which the two autopilots differ — identity, parameters,
mode numbers and which modes may be entered, arming and take-off rules, which setpoints are
accepted and what happens when they stop — behind one interface that
:class:`sim.autopilot.FakeAutopilot` calls. The core never asks which autopilot it is.

Facts and their sources are in ``mavlink-reference.md`` (section numbers below); where the
simulator chooses something the sources do not pin down, the code says "(inferred)".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from link.mavlink import TypeMask, dialect
from link.modes import Autopilot, Mode, mode_by_name
from sim.autopilot.params import ParamEncoding, ParamSpec, ParamType
from sim.autopilot.tasks import (
    Descent,
    FlightTask,
    Hold,
    Land,
    ReturnToLaunch,
    Setpoint,
    SetpointTask,
    Takeoff,
)
from sim.vehicle import MulticopterCommand, MulticopterParams, MulticopterState, euler_to_rotation

if TYPE_CHECKING:  # pragma: no cover
    from sim.autopilot.core import FakeAutopilot

__all__ = ["ArduPilotPersonality", "Personality", "Px4Personality", "personality_by_name"]

R = dialect  # MAV_RESULT_* and friends

_CAP_COMMON = (
    dialect.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | dialect.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | dialect.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | dialect.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
_CAP_GIMBAL_MANAGER = 262144  # MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER

_POS_BITS = int(TypeMask.X_IGNORE | TypeMask.Y_IGNORE | TypeMask.Z_IGNORE)
_VEL_BITS = int(TypeMask.VX_IGNORE | TypeMask.VY_IGNORE | TypeMask.VZ_IGNORE)
_ACC_BITS = int(TypeMask.AX_IGNORE | TypeMask.AY_IGNORE | TypeMask.AZ_IGNORE)

_MSG = {  # message ids used in the default stream tables
    "HEARTBEAT": 0, "SYS_STATUS": 1, "GPS_RAW_INT": 24, "ATTITUDE": 30,
    "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33, "VFR_HUD": 74, "DISTANCE_SENSOR": 132,
    "ALTITUDE": 141, "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245,
    "GIMBAL_MANAGER_STATUS": 281, "GIMBAL_DEVICE_ATTITUDE_STATUS": 285,
}


def _masked(mask: int, values: tuple[float, float, float], bits: tuple[int, int, int]) -> np.ndarray:
    return np.array([math.nan if mask & b else float(v) for v, b in zip(values, bits, strict=True)])


def _rotate_yaw(v: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Body-heading frame (forward, right) → NED for the x/y components; z unchanged."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = v.copy()
    out[0] = c * v[0] - s * v[1]
    out[1] = s * v[0] + c * v[1]
    return out


def _accel_to_velocity(acc: np.ndarray, state: MulticopterState, params: MulticopterParams) -> np.ndarray:
    """Velocity setpoint that makes the first-order velocity loop accelerate at ``acc``:
    ``v_sp = v + a * tau`` (the kinematic model has no separate acceleration loop)."""
    tau = np.array([params.tau_xy_s, params.tau_xy_s, params.tau_z_s])
    return state.velocity_ned_mps + acc * tau


class Personality:
    """Interface of an autopilot flavour. Subclasses fill in every rule."""

    autopilot: Autopilot
    name: str
    #: MAV_RESULT when a mode change, arming or disarming is refused.
    refusal: int
    param_encoding: ParamEncoding
    flight_sw_version: int
    flight_custom_version: bytes
    initial_mode: str
    #: Whether the gimbal manager ignores commands from components not in control.
    gimbal_requires_control: bool = True
    #: MAV_RESULT for SET_MESSAGE_INTERVAL on a message the autopilot cannot stream.
    unknown_interval_result: int = R.MAV_RESULT_DENIED

    # ------------------------------------------------------------------ identity

    def capabilities(self, has_gimbal: bool) -> int:
        raise NotImplementedError

    def param_specs(self) -> list[ParamSpec]:
        raise NotImplementedError

    def default_stream_hz(self) -> dict[int, float]:
        raise NotImplementedError

    def vehicle_params(self, base: MulticopterParams, ap: FakeAutopilot) -> MulticopterParams:
        """The vehicle limits this autopilot's parameters impose on ``base``."""
        return base

    def data_stream_groups(self) -> dict[int, tuple[int, ...]]:
        """REQUEST_DATA_STREAM groups (MAV_DATA_STREAM → message ids); empty = not handled."""
        return {}

    def mode(self, name: str) -> Mode:
        return mode_by_name(self.autopilot, name)

    # ------------------------------------------------------------------ rules

    def arm(self, ap: FakeAutopilot, force: bool) -> int:
        raise NotImplementedError

    def disarm(self, ap: FakeAutopilot, force: bool) -> int:
        if not ap.armed:
            return R.MAV_RESULT_ACCEPTED
        if not ap.vehicle.landed and not force:
            ap.statustext(R.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return self.refusal
        ap.set_armed(False, "command")
        return R.MAV_RESULT_ACCEPTED

    def takeoff(self, ap: FakeAutopilot, param7: float) -> int:
        raise NotImplementedError

    def request_mode(self, ap: FakeAutopilot, mode: Mode, source: str = "mavlink") -> int:
        """A mode change asked for over MAVLink (DO_SET_MODE, SET_MODE, LAND/RTL commands) or,
        with ``source="pilot"``, by the RC mode switch; returns a MAV_RESULT."""
        raise NotImplementedError

    def task_for_mode(self, ap: FakeAutopilot, mode: Mode) -> FlightTask:
        raise NotImplementedError

    def on_setpoint(self, ap: FakeAutopilot, msg: dialect.MAVLink_set_position_target_local_ned_message,
                    now_s: float) -> None:
        raise NotImplementedError

    def on_step(self, ap: FakeAutopilot, now_s: float) -> None:
        """Timeouts and task completions, once per physics step."""

    def on_pilot_sticks(self, ap: FakeAutopilot) -> None:
        """The pilot moved the sticks (default: no mode change)."""

    def land_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        raise NotImplementedError

    def preflight_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        raise NotImplementedError


# ============================================================================ PX4


class Px4Personality(Personality):
    """PX4 v1.15-like multicopter (mavlink-reference.md §1)."""

    autopilot = Autopilot.PX4
    name = "px4"
    refusal = R.MAV_RESULT_TEMPORARILY_REJECTED     # Commander: TRANSITION_DENIED → TEMP. REJECTED
    param_encoding = ParamEncoding.BYTEWISE
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255   # v1.15.0 official
    flight_custom_version = bytes.fromhex("6b69617466736d69")      # an 8-byte git hash
    initial_mode = "AUTO.LOITER"
    gimbal_requires_control = True
    unknown_interval_result = R.MAV_RESULT_DENIED                  # (inferred)

    #: Modes that PX4 refuses to arm in (inferred from its mode requirements).
    _NO_ARM = frozenset({"AUTO.RTL", "AUTO.LAND", "AUTO.MISSION", "AUTO.PRECLAND", "TERMINATION"})
    #: Modes the simulator can fly (others are refused: they need sticks or missions).
    _FLYABLE = frozenset({"MANUAL", "ALTCTL", "POSCTL", "STABILIZED", "ACRO", "OFFBOARD",
                          "AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL"})
    #: Proof of life needed to enter OFFBOARD: a setpoint at most this old, i.e. a stream
    #: faster than 2 Hz (PX4 docs). PX4's code only checks age < COM_OF_LOSS_T; the
    #: simulator is stricter on purpose.
    OFFBOARD_ENTRY_MAX_AGE_S = 0.5

    def capabilities(self, has_gimbal: bool) -> int:
        caps = _CAP_COMMON | dialect.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        return caps | (_CAP_GIMBAL_MANAGER if has_gimbal else 0)

    def param_specs(self) -> list[ParamSpec]:
        f, i = ParamType.REAL32, ParamType.INT32
        return [
            ParamSpec("MAV_SYS_ID", 1, i, "system id"),
            ParamSpec("MIS_TAKEOFF_ALT", 2.5, f, "default take-off height (m)"),
            ParamSpec("MPC_TKO_SPEED", 1.5, f, "take-off climb rate (m/s)"),
            ParamSpec("MPC_LAND_SPEED", 0.7, f, "final landing descent rate (m/s)"),
            ParamSpec("MPC_LAND_ALT2", 5.0, f, "height below which landing is slow (m)"),
            ParamSpec("MPC_Z_V_AUTO_DN", 1.5, f, "auto-mode descent rate (m/s)"),
            ParamSpec("MPC_XY_VEL_MAX", 12.0, f, "max horizontal speed (m/s)"),
            ParamSpec("MPC_XY_CRUISE", 5.0, f, "auto-mode cruise speed (m/s)"),
            ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, f, "max climb rate (m/s)"),
            ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, f, "max descent rate (m/s)"),
            ParamSpec("MPC_YAWRAUTO_MAX", 45.0, f, "max yaw rate (deg/s)"),
            ParamSpec("COM_OF_LOSS_T", 1.0, f, "offboard-loss timeout (s)"),
            ParamSpec("COM_OBL_RC_ACT", 0, i, "offboard-loss action: 0 Position 1 Altitude "
                      "2 Stabilized 3 Return 4 Land 5 Hold 6 Terminate 7 Disarm"),
            ParamSpec("COM_RC_OVERRIDE", 1, i, "stick override: bit 0 auto modes, bit 1 offboard"),
            ParamSpec("COM_DISARM_LAND", 2.0, f, "auto-disarm after landing (s)"),
            ParamSpec("COM_DISARM_PRFLT", 10.0, f, "auto-disarm if no take-off (s)"),
            ParamSpec("RTL_RETURN_ALT", 60.0, f, "return height (m)"),
            ParamSpec("MNT_MODE_IN", 4, i, "gimbal input: 4 = MAVLink gimbal v2"),
            ParamSpec("MNT_MODE_OUT", 2, i, "gimbal output: 2 = MAVLink gimbal v2"),
        ]

    def default_stream_hz(self) -> dict[int, float]:
        m = _MSG
        return {m["HEARTBEAT"]: 1.0, m["SYS_STATUS"]: 1.0, m["GPS_RAW_INT"]: 1.0,
                m["ATTITUDE"]: 20.0, m["LOCAL_POSITION_NED"]: 10.0, m["GLOBAL_POSITION_INT"]: 10.0,
                m["VFR_HUD"]: 4.0, m["ALTITUDE"]: 5.0, m["HOME_POSITION"]: 0.5,
                m["EXTENDED_SYS_STATE"]: 1.0, m["GIMBAL_MANAGER_STATUS"]: 5.0,
                m["GIMBAL_DEVICE_ATTITUDE_STATUS"]: 10.0, m["DISTANCE_SENSOR"]: 0.0}

    def vehicle_params(self, base: MulticopterParams, ap: FakeAutopilot) -> MulticopterParams:
        p = ap.params
        return _replace(base, max_speed_xy_mps=p.get("MPC_XY_VEL_MAX"),
                        max_speed_up_mps=p.get("MPC_Z_VEL_MAX_UP"),
                        max_speed_down_mps=p.get("MPC_Z_VEL_MAX_DN"),
                        max_yaw_rate_rads=math.radians(p.get("MPC_YAWRAUTO_MAX")))

    # ------------------------------------------------------------------ offboard stream

    def _offboard_available(self, ap: FakeAutopilot, now_s: float) -> bool:
        last = ap.last_valid_setpoint_s
        return last is not None and now_s - last <= self.OFFBOARD_ENTRY_MAX_AGE_S

    # ------------------------------------------------------------------ rules

    def arm(self, ap: FakeAutopilot, force: bool) -> int:
        if ap.armed:
            return R.MAV_RESULT_ACCEPTED
        if not force:
            reason = ap.prearm_failure
            if reason is None and ap.mode.name in self._NO_ARM:
                reason = f"Arming denied: {ap.mode.name} mode not armable"
            if reason is None and ap.mode.name == "OFFBOARD" and not self._offboard_available(ap, ap.now_s):
                reason = "Arming denied: no offboard signal"
            if reason is not None:
                ap.statustext(R.MAV_SEVERITY_CRITICAL, reason)
                return self.refusal
        ap.set_armed(True, "command")
        return R.MAV_RESULT_ACCEPTED

    def takeoff(self, ap: FakeAutopilot, param7: float) -> int:
        # param7 is AMSL; NaN → MIS_TAKEOFF_ALT above home (§1.5). Commander only switches to
        # AUTO.TAKEOFF; the navigator then climbs (once armed), never descends.
        if not ap.vehicle.landed and ap.mode.name == "AUTO.TAKEOFF":
            return R.MAV_RESULT_ACCEPTED
        if math.isfinite(param7):
            height = param7 - ap.home_amsl_m
        else:
            height = ap.params.get("MIS_TAKEOFF_ALT")
        if height <= ap.vehicle.height_m:
            ap.statustext(R.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
            height = ap.vehicle.height_m
        ap.takeoff_height_m = height
        ap.enter_mode(self.mode("AUTO.TAKEOFF"), "takeoff")
        return R.MAV_RESULT_ACCEPTED

    def request_mode(self, ap: FakeAutopilot, mode: Mode, source: str = "mavlink") -> int:
        if mode.name not in self._FLYABLE:
            return self.refusal
        if mode.name == "OFFBOARD" and not self._offboard_available(ap, ap.now_s):
            ap.statustext(R.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return self.refusal
        if mode.name == "AUTO.TAKEOFF":
            ap.takeoff_height_m = ap.params.get("MIS_TAKEOFF_ALT")
        if mode.name != ap.mode.name:
            ap.enter_mode(mode, source)
        return R.MAV_RESULT_ACCEPTED

    def task_for_mode(self, ap: FakeAutopilot, mode: Mode) -> FlightTask:
        state, vp = ap.vehicle, ap.vehicle_params
        name = mode.name
        if name == "OFFBOARD":
            return SetpointTask(state, vp)
        if name == "AUTO.TAKEOFF":
            return Takeoff(state.position_ned_m[0], state.position_ned_m[1], ap.takeoff_height_m,
                           ap.params.get("MPC_TKO_SPEED"), state.yaw_rad)
        if name == "AUTO.LAND":
            return Land(state.position_ned_m[0], state.position_ned_m[1], self._descent(ap), state.yaw_rad)
        if name == "AUTO.RTL":
            return ReturnToLaunch(np.zeros(3), ap.params.get("RTL_RETURN_ALT"),
                                  ap.params.get("MPC_XY_CRUISE"), self._descent(ap), state.yaw_rad)
        # Hold, Position/Altitude/Stabilized with centred sticks: hold where it stops.
        return Hold.here(state, vp)

    def _descent(self, ap: FakeAutopilot) -> Descent:
        return Descent(ap.params.get("MPC_Z_V_AUTO_DN"), ap.params.get("MPC_LAND_SPEED"),
                       ap.params.get("MPC_LAND_ALT2"))

    def on_setpoint(self, ap: FakeAutopilot, msg: dialect.MAVLink_set_position_target_local_ned_message,
                    now_s: float) -> None:
        sp = decode_px4_setpoint(msg, ap.vehicle, ap.vehicle_params, now_s)
        if sp is None:
            ap.rejected_setpoints += 1
            return
        ap.last_valid_setpoint_s = now_s          # proof of life in any mode
        if isinstance(ap.task, SetpointTask) and ap.mode.name == "OFFBOARD":
            ap.task.apply(sp)

    def on_step(self, ap: FakeAutopilot, now_s: float) -> None:
        if ap.mode.name == "OFFBOARD" and ap.armed:
            last = ap.last_valid_setpoint_s
            if last is None or now_s - last > ap.params.get("COM_OF_LOSS_T"):
                self._offboard_lost(ap)
        if ap.mode.name == "AUTO.TAKEOFF" and ap.task.finished:
            ap.enter_mode(self.mode("AUTO.LOITER"), "takeoff complete")

    def on_pilot_sticks(self, ap: FakeAutopilot) -> None:
        # COM_RC_OVERRIDE: bit 0 auto modes, bit 1 offboard → Position mode (§1.9).
        bits = int(ap.params.get("COM_RC_OVERRIDE"))
        name = ap.mode.name
        if (name.startswith("AUTO.") and bits & 1) or (name == "OFFBOARD" and bits & 2):
            ap.statustext(R.MAV_SEVERITY_WARNING, "Pilot took over using sticks")
            ap.enter_mode(self.mode("POSCTL"), "pilot sticks")

    def _offboard_lost(self, ap: FakeAutopilot) -> None:
        action = int(ap.params.get("COM_OBL_RC_ACT"))
        ap.statustext(R.MAV_SEVERITY_CRITICAL, "Failsafe: offboard control lost")
        target = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "AUTO.RTL", 4: "AUTO.LAND",
                  5: "AUTO.LOITER"}.get(action)
        if target is None:                       # 6 terminate, 7 disarm: motors off
            ap.set_armed(False, "offboard loss")
            ap.enter_mode(self.mode("AUTO.LOITER"), "offboard loss")
            return
        ap.enter_mode(self.mode(target), "offboard loss")

    def land_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        return ap.params.get("COM_DISARM_LAND")

    def preflight_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        return ap.params.get("COM_DISARM_PRFLT")


def decode_px4_setpoint(msg: dialect.MAVLink_set_position_target_local_ned_message,
                        state: MulticopterState, params: MulticopterParams,
                        now_s: float) -> Setpoint | None:
    """PX4's reading of SET_POSITION_TARGET_LOCAL_NED, or None where PX4 drops it (§1.6, §1.7).

    Frames LOCAL_NED (1) and BODY_NED (8) only; every ignored field is NaN and axes mix
    freely; no valid position/velocity/acceleration, or FORCE with acceleration → dropped.
    BODY_NED: position ignored, velocity x/y rotated by the yaw only, acceleration by the
    full attitude; yaw is absolute in both frames.
    """
    frame = msg.coordinate_frame
    if frame not in (dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_FRAME_BODY_NED):
        return None
    mask = int(msg.type_mask)
    pos = _masked(mask, (msg.x, msg.y, msg.z), (1, 2, 4))
    vel = _masked(mask, (msg.vx, msg.vy, msg.vz), (8, 16, 32))
    acc = _masked(mask, (msg.afx, msg.afy, msg.afz), (64, 128, 256))
    if mask & TypeMask.FORCE_SET and np.isfinite(acc).any():
        return None
    if frame == dialect.MAV_FRAME_BODY_NED:
        pos[:] = math.nan
        vel = _rotate_yaw(vel, state.yaw_rad)
        acc = euler_to_rotation(state.roll_rad, state.pitch_rad, state.yaw_rad) @ acc
    if not (np.isfinite(pos).any() or np.isfinite(vel).any() or np.isfinite(acc).any()):
        return None
    if not all(math.isfinite(v) or math.isnan(v) for v in (*pos, *vel, *acc)):
        return None
    accel_axes = np.isnan(vel) & np.isfinite(acc) & np.isnan(pos)
    if accel_axes.any():
        vel = np.where(accel_axes, _accel_to_velocity(np.nan_to_num(acc), state, params), vel)
    yaw = math.nan if mask & TypeMask.YAW_IGNORE else float(msg.yaw)
    yaw_rate = math.nan if mask & TypeMask.YAW_RATE_IGNORE else float(msg.yaw_rate)
    if math.isinf(yaw) or math.isinf(yaw_rate):
        return None
    cmd = MulticopterCommand(position_ned_m=pos, velocity_ned_mps=vel, yaw_rad=yaw, yaw_rate_rads=yaw_rate)
    return Setpoint(cmd, now_s, velocity_like=not np.isfinite(pos).any())


# ============================================================================ ArduPilot


class ArduPilotPersonality(Personality):
    """ArduCopter 4.5-like (mavlink-reference.md §2)."""

    autopilot = Autopilot.ARDUPILOT
    name = "ardupilot"
    refusal = R.MAV_RESULT_FAILED                  # AP_Arming / set_mode failures → FAILED
    param_encoding = ParamEncoding.C_CAST
    flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 255    # 4.5.7 official
    flight_custom_version = b"3f1e5a7c"                             # 8 ASCII hash characters
    initial_mode = "STABILIZE"
    gimbal_requires_control = False                # AP_Mount accepts commands from anyone
    unknown_interval_result = R.MAV_RESULT_FAILED  # "No ap_message for mavlink id" (§5.2)

    #: Modes ArduCopter can be armed in (inferred from Mode::allows_arming).
    _ARMABLE = frozenset({"STABILIZE", "ACRO", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD",
                          "SPORT", "DRIFT", "FLOWHOLD", "BRAKE"})
    #: Modes that accept a GCS take-off with navigation (Mode::has_user_takeoff(true)).
    _USER_TAKEOFF = frozenset({"GUIDED", "LOITER", "POSHOLD"})
    _FLYABLE = frozenset({"STABILIZE", "ACRO", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND",
                          "POSHOLD", "BRAKE", "SPORT", "DRIFT", "FLOWHOLD", "SMART_RTL"})
    #: Accepted frames for SET_POSITION_TARGET_LOCAL_NED (§2.2).
    _FRAMES = (dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_FRAME_LOCAL_OFFSET_NED,
               dialect.MAV_FRAME_BODY_NED, dialect.MAV_FRAME_BODY_OFFSET_NED)

    def capabilities(self, has_gimbal: bool) -> int:
        caps = _CAP_COMMON | dialect.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        return caps | (_CAP_GIMBAL_MANAGER if has_gimbal else 0)

    def param_specs(self) -> list[ParamSpec]:
        f, i8, i16 = ParamType.REAL32, ParamType.INT8, ParamType.INT16
        return [
            ParamSpec("SYSID_THISMAV", 1, i16, "system id"),
            ParamSpec("GUID_TIMEOUT", 3.0, f, "guided velocity/accel timeout (s)"),
            ParamSpec("WPNAV_SPEED", 1000.0, f, "horizontal speed (cm/s)"),
            ParamSpec("WPNAV_SPEED_UP", 250.0, f, "climb rate (cm/s)"),
            ParamSpec("WPNAV_SPEED_DN", 150.0, f, "descent rate (cm/s)"),
            ParamSpec("WPNAV_ACCEL", 250.0, f, "horizontal acceleration (cm/s/s)"),
            ParamSpec("LAND_SPEED", 50.0, i16, "final landing descent rate (cm/s)"),
            ParamSpec("LAND_SPEED_HIGH", 0.0, i16, "landing rate above LAND_ALT_LOW (cm/s, 0 = WPNAV_SPEED_DN)"),
            ParamSpec("LAND_ALT_LOW", 1000.0, i16, "height below which landing is slow (cm)"),
            ParamSpec("RTL_ALT", 1500.0, i16, "return height (cm)"),
            ParamSpec("RTL_SPEED", 0.0, i16, "return speed (cm/s, 0 = WPNAV_SPEED)"),
            ParamSpec("DISARM_DELAY", 10, i8, "auto-disarm on the ground (s)"),
            ParamSpec("ANGLE_MAX", 3000.0, i16, "max lean angle (cdeg)"),
            ParamSpec("MNT1_TYPE", 1, i8, "mount type (1 = servo)"),
        ]

    def default_stream_hz(self) -> dict[int, float]:
        # SRx_* defaults in SITL are 4 Hz-ish; EXTENDED_SYS_STATE and HOME_POSITION are in
        # no stream and must be requested (§5.2). Set higher here for a smooth follow loop.
        m = _MSG
        return {m["HEARTBEAT"]: 1.0, m["SYS_STATUS"]: 1.0, m["GPS_RAW_INT"]: 1.0,
                m["ATTITUDE"]: 20.0, m["LOCAL_POSITION_NED"]: 10.0, m["GLOBAL_POSITION_INT"]: 10.0,
                m["VFR_HUD"]: 4.0, m["ALTITUDE"]: 0.0, m["HOME_POSITION"]: 0.0,
                m["EXTENDED_SYS_STATE"]: 0.0, m["GIMBAL_MANAGER_STATUS"]: 0.0,
                m["GIMBAL_DEVICE_ATTITUDE_STATUS"]: 10.0, m["DISTANCE_SENSOR"]: 0.0}

    def vehicle_params(self, base: MulticopterParams, ap: FakeAutopilot) -> MulticopterParams:
        p = ap.params
        return _replace(base, max_speed_xy_mps=p.get("WPNAV_SPEED") / 100.0,
                        max_speed_up_mps=p.get("WPNAV_SPEED_UP") / 100.0,
                        max_speed_down_mps=p.get("WPNAV_SPEED_DN") / 100.0,
                        max_accel_xy_mps2=p.get("WPNAV_ACCEL") / 100.0,
                        max_tilt_rad=math.radians(p.get("ANGLE_MAX") / 100.0))

    def data_stream_groups(self) -> dict[int, tuple[int, ...]]:
        # ArduCopter's stream groups, restricted to what the simulator sends (§5.2).
        m = _MSG
        return {
            dialect.MAV_DATA_STREAM_EXTENDED_STATUS: (m["SYS_STATUS"], m["GPS_RAW_INT"]),
            dialect.MAV_DATA_STREAM_POSITION: (m["GLOBAL_POSITION_INT"], m["LOCAL_POSITION_NED"]),
            dialect.MAV_DATA_STREAM_EXTRA1: (m["ATTITUDE"],),
            dialect.MAV_DATA_STREAM_EXTRA2: (m["VFR_HUD"],),
            dialect.MAV_DATA_STREAM_EXTRA3: (m["DISTANCE_SENSOR"], m["GIMBAL_DEVICE_ATTITUDE_STATUS"]),
        }

    def arm(self, ap: FakeAutopilot, force: bool) -> int:
        if ap.armed:
            return R.MAV_RESULT_ACCEPTED
        if not force:
            reason = ap.prearm_failure
            if reason is None and ap.mode.name not in self._ARMABLE:
                reason = f"Arm: Mode not armable ({ap.mode.name})"
            if reason is not None:
                ap.statustext(R.MAV_SEVERITY_CRITICAL, reason)
                return self.refusal
        ap.set_armed(True, "command")
        return R.MAV_RESULT_ACCEPTED

    def takeoff(self, ap: FakeAutopilot, param7: float) -> int:
        # param7 = height above home (m); armed, landed, a user-takeoff mode, above us (§2.5).
        if not ap.armed or not ap.vehicle.landed or ap.mode.name not in self._USER_TAKEOFF:
            return R.MAV_RESULT_FAILED
        if not math.isfinite(param7) or param7 <= ap.vehicle.height_m:
            return R.MAV_RESULT_FAILED
        state = ap.vehicle
        ap.task = Takeoff(state.position_ned_m[0], state.position_ned_m[1], float(param7),
                          ap.params.get("WPNAV_SPEED_UP") / 100.0, state.yaw_rad)
        return R.MAV_RESULT_ACCEPTED

    def request_mode(self, ap: FakeAutopilot, mode: Mode, source: str = "mavlink") -> int:
        if mode.name not in self._FLYABLE:
            return self.refusal
        if mode.name in ("RTL", "SMART_RTL") and ap.vehicle.landed:
            return self.refusal                    # RTL cannot be entered on the ground
        if mode.name != ap.mode.name:
            ap.enter_mode(mode, source)
        return R.MAV_RESULT_ACCEPTED

    def task_for_mode(self, ap: FakeAutopilot, mode: Mode) -> FlightTask:
        state, vp = ap.vehicle, ap.vehicle_params
        name = mode.name
        if name == "GUIDED":
            return SetpointTask(state, vp)
        if name == "LAND":
            return Land(state.position_ned_m[0], state.position_ned_m[1], self._descent(ap), state.yaw_rad)
        if name in ("RTL", "SMART_RTL"):
            rtl_speed = ap.params.get("RTL_SPEED")
            cruise = (rtl_speed if rtl_speed > 0 else ap.params.get("WPNAV_SPEED")) / 100.0
            return ReturnToLaunch(np.zeros(3), ap.params.get("RTL_ALT") / 100.0, cruise,
                                  self._descent(ap), state.yaw_rad)
        return Hold.here(state, vp)

    def _descent(self, ap: FakeAutopilot) -> Descent:
        fast = ap.params.get("LAND_SPEED_HIGH") or ap.params.get("WPNAV_SPEED_DN")
        return Descent(fast / 100.0, ap.params.get("LAND_SPEED") / 100.0, ap.params.get("LAND_ALT_LOW") / 100.0)

    def on_setpoint(self, ap: FakeAutopilot, msg: dialect.MAVLink_set_position_target_local_ned_message,
                    now_s: float) -> None:
        if ap.mode.name != "GUIDED":
            ap.rejected_setpoints += 1             # ignored outside GUIDED
            return
        task = ap.task
        sp = decode_ardupilot_setpoint(msg, ap.vehicle, ap.vehicle_params, now_s)
        if not isinstance(task, SetpointTask):     # taking off in GUIDED: the target waits
            task = ap.task = SetpointTask(ap.vehicle, ap.vehicle_params)
        if sp is None:
            ap.rejected_setpoints += 1
            task.brake(ap.vehicle)                 # bad frame / mask / force: stop and hold
            return
        ap.last_valid_setpoint_s = now_s
        task.apply(sp)

    def on_step(self, ap: FakeAutopilot, now_s: float) -> None:
        task = ap.task
        if isinstance(task, SetpointTask) and task.setpoint is not None and task.setpoint.velocity_like:
            if now_s - task.setpoint.received_s > ap.params.get("GUID_TIMEOUT"):
                task.brake(ap.vehicle)             # stays GUIDED, brakes to a hover (§2.3)
        if isinstance(task, Takeoff) and task.finished and ap.mode.name == "GUIDED":
            ap.task = SetpointTask(ap.vehicle, ap.vehicle_params)

    def land_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        return 1.0   # LAND disarms right after the land detector (inferred ~1 s)

    def preflight_disarm_delay_s(self, ap: FakeAutopilot) -> float:
        return ap.params.get("DISARM_DELAY")


def decode_ardupilot_setpoint(msg: dialect.MAVLink_set_position_target_local_ned_message,
                              state: MulticopterState, params: MulticopterParams,
                              now_s: float) -> Setpoint | None:
    """ArduCopter's reading of SET_POSITION_TARGET_LOCAL_NED in GUIDED, None = "stop" (§2.2–2.4).

    Frames 1, 7, 8, 9; an axis group counts only if none of its three ignore bits is set;
    FORCE → stop; body frames rotate x/y by the yaw and make positions offsets from the
    vehicle; LOCAL_OFFSET_NED positions are offsets too; yaw in body frames is relative.
    Neither yaw nor yaw rate → default auto-yaw (face the direction of travel).
    """
    frame = msg.coordinate_frame
    if frame not in ArduPilotPersonality._FRAMES:
        return None
    mask = int(msg.type_mask)
    if mask & TypeMask.FORCE_SET:
        return None
    use_pos = not mask & _POS_BITS
    use_vel = not mask & _VEL_BITS
    use_acc = not mask & _ACC_BITS
    use_yaw = not mask & TypeMask.YAW_IGNORE
    use_rate = not mask & TypeMask.YAW_RATE_IGNORE
    # Only the fields in use must be sane (ArduPilot's sane_vector checks per group).
    used = ((use_pos, (msg.x, msg.y, msg.z)), (use_vel, (msg.vx, msg.vy, msg.vz)),
            (use_acc, (msg.afx, msg.afy, msg.afz)), (use_yaw, (msg.yaw,)), (use_rate, (msg.yaw_rate,)))
    if not all(math.isfinite(v) for flag, group in used if flag for v in group):
        return None
    body = frame in (dialect.MAV_FRAME_BODY_NED, dialect.MAV_FRAME_BODY_OFFSET_NED)
    offset = frame != dialect.MAV_FRAME_LOCAL_NED
    nan3 = np.full(3, math.nan)
    pos = np.array([msg.x, msg.y, msg.z], dtype=float) if use_pos else nan3.copy()
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float) if use_vel else nan3.copy()
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=float) if use_acc else nan3.copy()
    if body:
        pos, vel, acc = (_rotate_yaw(v, state.yaw_rad) for v in (pos, vel, acc))
    if use_pos and offset:
        pos = state.position_ned_m + pos
    if not (use_pos or use_vel or use_acc):
        return None
    if use_acc and not use_vel and not use_pos:
        vel = _accel_to_velocity(acc, state, params)
    yaw = float(msg.yaw) + (state.yaw_rad if body else 0.0) if use_yaw else math.nan
    yaw_rate = float(msg.yaw_rate) if use_rate else math.nan
    if use_yaw and use_rate:
        yaw_rate = math.nan       # go to the heading (at most at that rate: not modelled)
    cmd = MulticopterCommand(position_ned_m=pos, velocity_ned_mps=vel, yaw_rad=yaw, yaw_rate_rads=yaw_rate)
    return Setpoint(cmd, now_s, velocity_like=not use_pos, auto_yaw=not (use_yaw or use_rate))


def _replace(params: MulticopterParams, **changes: float) -> MulticopterParams:
    import dataclasses

    return dataclasses.replace(params, **changes)


def personality_by_name(name: str) -> Personality:
    """``"px4"`` or ``"ardupilot"`` (also ``"ap"``, ``"arducopter"``)."""
    key = name.strip().lower()
    if key == "px4":
        return Px4Personality()
    if key in ("ardupilot", "ap", "arducopter", "apm"):
        return ArduPilotPersonality()
    raise ValueError(f"unknown autopilot personality {name!r}; known: px4, ardupilot")
