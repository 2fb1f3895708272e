"""The firmware's MAVLink endpoint: bytes from the UART in, bytes to the UART out.

It speaks as ArduCopter does (ardupilotmega dialect, MAV_TYPE_QUADROTOR on
MAV_AUTOPILOT_ARDUPILOTMEGA, ArduCopter's mode numbers) so pymavlink and stock
ground stations name things right.  Per firmware tick the owner calls
:meth:`Endpoint.receive` with the bytes the UART delivered, runs the
firmware tick, then writes :meth:`Endpoint.transmit`'s bytes.  Time is the
firmware's tick counter; nothing here reads a clock.

Streams are scheduled in ticks.  MAV_CMD_SET_MESSAGE_INTERVAL sets one
message's interval (-1 off, 0 default); REQUEST_DATA_STREAM sets ArduPilot's
stream groups.  Refusals are answered, never silent: COMMAND_ACK carries the
result and, for a refused arm, a reason code in ``result_param2`` with the
words in a STATUSTEXT.
"""
from __future__ import annotations

import math
from collections import Counter, deque

from flightmath.mavlink_codec import make_codec, mavlink
from flightmath.params import ConfigError
from flightmath.quaternion import to_euler
from firmware_sim import hal

from . import param_table
from .config import MODE_GUIDED_NOGPS
from .loop import Firmware
from .param_table import ParamStore

M = mavlink
HEARTBEAT_TICKS = 100  # 1 Hz at 100 Hz
QUATERNION_NORM_TOLERANCE = 1e-3

# ArduPilot's stream groups (GCS_MAVLink, "SRx_" parameters).
STREAMS = {
    M.MAV_DATA_STREAM_RAW_SENSORS: ("SCALED_IMU",),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHANNELS", "SERVO_OUTPUT_RAW"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    M.MAV_DATA_STREAM_EXTRA3: ("DISTANCE_SENSOR", "SYSTEM_TIME"),
}
MESSAGE_IDS = {name: getattr(M, f"MAVLINK_MSG_ID_{name}") for names in STREAMS.values() for name in names}
DEFAULT_RATES_HZ = {"SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0}

# result_param2 of a refused arm: which check failed.
ARM_REASONS = ("gyro calibration", "IMU", "compass", "sonar", "RC", "throttle", "level")


def _arm_reason_code(reason: str) -> int:
    for code, word in enumerate(ARM_REASONS, 1):
        if word.lower() in reason.lower():
            return code
    return 0


class Endpoint:
    def __init__(self, firmware: Firmware, store: ParamStore, *, key: bytes | None = None,
                 system_id: int = 1, component_id: int = 1, signing_timestamp: int = 0):
        self.fw = firmware
        self.store = store
        self.system_id, self.component_id = system_id, component_id
        self.codec = make_codec(system_id, component_id, key, initial_timestamp=signing_timestamp)
        self.intervals: dict[str, int] = {}   # message name -> ticks (absent: off)
        for name, hz in DEFAULT_RATES_HZ.items():
            self.intervals[name] = max(1, round(100 / hz))
        self.counters: Counter = Counter()
        # (time_boot_ms the sender gave, boot ms when applied) per accepted
        # setpoint; bounded, so a long flight cannot grow it without limit.
        self.setpoint_log: deque = deque(maxlen=100_000)
        self._out: list[bytes] = []
        self._said = 0
        self._setpoint_reported = False
        self._param_queue: list[int] = []

    # ------------------------------------------------------------ receive
    def receive(self, data: bytes) -> None:
        if not data:
            return
        try:
            msgs = self.codec.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; never let bytes crash the loop
            self.counters["rx_parser_errors"] += 1
            return
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                self.counters["rx_bad_signature" if "signature" in reason else "rx_bad_data"] += 1
                continue
            self.counters["rx_packets"] += 1
            target = getattr(msg, "target_system", None)
            if target is not None and target not in (0, self.system_id):
                self.counters["rx_wrong_target"] += 1
                continue
            handler = getattr(self, f"_on_{kind.lower()}", None)
            if handler is None:
                self.counters["rx_unhandled"] += 1
                continue
            handler(msg)

    def _on_heartbeat(self, msg) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            self.fw.gcs_heartbeat()

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our boot time, echo theirs
            self._send(M.MAVLink_timesync_message(self._boot_ns(), msg.ts1))

    def _on_command_long(self, msg) -> None:
        cmd = msg.command
        result, detail = M.MAV_RESULT_UNSUPPORTED, 0
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result, detail = self._arm_disarm(msg.param1, msg.param2)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(int(msg.param1), int(msg.param2))
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(msg.param1), msg.param2)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(int(msg.param1))
        self._send(M.MAVLink_command_ack_message(cmd, result, 0, detail, msg.get_srcSystem(),
                                                 msg.get_srcComponent()))

    def _arm_disarm(self, arm: float, force: float) -> tuple[int, int]:
        if arm == 1.0:
            if self.fw.armed:
                return M.MAV_RESULT_ACCEPTED, 0
            reasons = self.fw.arm()
            if reasons:
                return M.MAV_RESULT_DENIED, _arm_reason_code(reasons[0])
            return M.MAV_RESULT_ACCEPTED, 0
        if arm == 0.0:
            self.fw.disarm("Disarming motors")
            return M.MAV_RESULT_ACCEPTED, 0
        return M.MAV_RESULT_DENIED, 0

    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED if self.fw.set_mode(custom_mode) else M.MAV_RESULT_DENIED

    def _on_set_mode(self, msg) -> None:
        self._set_mode(msg.base_mode, msg.custom_mode)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        name = next((n for n, i in MESSAGE_IDS.items() if i == msg_id), None)
        if name is None or not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED
        if interval_us < 0:
            self.intervals.pop(name, None)
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(name)
            if hz:
                self.intervals[name] = max(1, round(100 / hz))
            else:
                self.intervals.pop(name, None)
        else:
            self.intervals[name] = max(1, round(interval_us / 10_000))
        return M.MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        name = next((n for n, i in MESSAGE_IDS.items() if i == msg_id), None)
        if name is None:
            return M.MAV_RESULT_DENIED
        self._send(getattr(self, f"_msg_{name.lower()}")())
        return M.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg) -> None:
        groups = STREAMS if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else \
            {msg.req_stream_id: STREAMS.get(msg.req_stream_id, ())}
        for names in groups.values():
            for name in names:
                if msg.start_stop and msg.req_message_rate > 0:
                    self.intervals[name] = max(1, round(100 / msg.req_message_rate))
                else:
                    self.intervals.pop(name, None)

    def _on_set_attitude_target(self, msg) -> None:
        q = (msg.q[0], msg.q[1], msg.q[2], msg.q[3])
        fields = (*q, msg.thrust, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        norm = math.sqrt(sum(v * v for v in q)) if all(map(math.isfinite, q)) else math.nan
        if not all(map(math.isfinite, fields)):
            self._reject_setpoint("non-finite field")
        elif abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            self._reject_setpoint(f"quaternion norm {norm:.4f}")
        elif not 0.0 <= msg.thrust <= 1.0:
            self._reject_setpoint(f"thrust {msg.thrust:.3f} outside 0..1")
        elif msg.type_mask & (M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                              | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE):
            self._reject_setpoint("attitude and thrust are both required")
        elif self.fw.mode != MODE_GUIDED_NOGPS:
            self.counters["setpoints_ignored_not_guided"] += 1
        else:
            self.counters["setpoints_accepted"] += 1
            self.fw.set_attitude_target(q, msg.thrust)
            # The sender's time_boot_ms: the ground station puts the capture
            # time of the frame the setpoint answers there (loop latency).
            self.setpoint_log.append((msg.time_boot_ms, self._boot_ms()))

    def _reject_setpoint(self, why: str) -> None:
        self.counters["setpoints_rejected"] += 1
        if not self._setpoint_reported:  # once, so a bad sender cannot flood the link
            self._setpoint_reported = True
            self._statustext(M.MAV_SEVERITY_WARNING, f"SET_ATTITUDE_TARGET rejected: {why}")

    def _on_rc_channels_override(self, msg) -> None:
        self.fw.rc_override([getattr(msg, f"chan{i}_raw") for i in range(1, 9)])

    # ----------------------------------------------------------- parameters
    def _on_param_request_list(self, msg) -> None:
        self._param_queue = list(range(len(param_table.NAMES)))

    def _on_param_request_read(self, msg) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        index = msg.param_index
        if index >= 0:
            if index < len(param_table.NAMES):
                self._send(self._param_value(index))
        elif name in param_table.NAMES:
            self._send(self._param_value(param_table.NAMES.index(name)))

    def _on_param_set(self, msg) -> None:
        name = msg.param_id.rstrip("\x00")
        if name not in param_table.NAMES:
            self._statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown {name[:30]}")
            return
        try:
            params = self.store.set(name, float(msg.param_value))
            self.fw.update_params(params)
        except (ConfigError, ValueError) as exc:
            self._statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET {name}: {getattr(exc, 'problem', exc)}")
        # Always answer with the value now in force (the ArduPilot convention).
        self._send(self._param_value(param_table.NAMES.index(name)))

    def _param_value(self, index: int):
        name = param_table.NAMES[index]
        return M.MAVLink_param_value_message(name.encode(), param_table.get(self.store.params, name),
                                             M.MAV_PARAM_TYPE_REAL32, len(param_table.NAMES), index)

    # ------------------------------------------------------------- transmit
    def transmit(self) -> bytes:
        k = self.fw.tick_count
        if k % HEARTBEAT_TICKS == 0:
            self._send(self._msg_heartbeat())
        for name, every in self.intervals.items():
            if k % every == 0:
                self._send(getattr(self, f"_msg_{name.lower()}")())
        # A parameter list trickles out a few per tick so it cannot starve
        # the telemetry the flow pipeline needs.
        for _ in range(min(2, len(self._param_queue))):
            self._send(self._param_value(self._param_queue.pop(0)))
        st = self.fw.status
        if self._said < st.messages_total:
            new = min(st.messages_total - self._said, len(st.messages))  # older ones are gone
            for text in list(st.messages)[len(st.messages) - new:]:
                self._statustext(M.MAV_SEVERITY_INFO, text)
            self._said = st.messages_total
        out, self._out = b"".join(self._out), []
        return out

    def _send(self, msg) -> None:
        self._out.append(self.codec.encode(msg))
        self.counters["tx_packets"] += 1

    def _statustext(self, severity: int, text: str) -> None:
        self._send(M.MAVLink_statustext_message(severity, text[:50].encode()))

    def _boot_ms(self) -> int:
        return self.fw.tick_count * 1000 // self.fw.params.loop_rate_hz

    def _boot_ns(self) -> int:
        return self.fw.tick_count * 1_000_000_000 // self.fw.params.loop_rate_hz

    def _msg_heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.fw.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        state = M.MAV_STATE_ACTIVE if self.fw.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           base, self.fw.mode, state, 3)

    def _msg_sys_status(self):
        h = self.fw.status.health
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
                   | M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)
        healthy = 0
        for ok, bit in ((h.imu_ok, M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
                        (h.mag_ok, M.MAV_SYS_STATUS_SENSOR_3D_MAG),
                        (h.sonar_ok, M.MAV_SYS_STATUS_SENSOR_LASER_POSITION),
                        (h.rc_ok, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)):
            healthy |= bit if ok else 0
        bad = self.counters["rx_bad_data"] + self.counters["rx_bad_signature"]
        return M.MAVLink_sys_status_message(sensors, sensors, healthy, 0, 11100, -1, -1, 0,
                                            min(bad, 65535), 0, 0, 0, 0)

    def _msg_attitude(self):
        st = self.fw.status
        r, p, y = to_euler(st.q)
        w = st.gyro_rad_s - st.bias_rad_s
        return M.MAVLink_attitude_message(self._boot_ms(), r, p, y, w[0], w[1], w[2])

    def _msg_attitude_quaternion(self):
        st = self.fw.status
        q, w = st.q, st.gyro_rad_s - st.bias_rad_s
        return M.MAVLink_attitude_quaternion_message(self._boot_ms(), q[0], q[1], q[2], q[3],
                                                     w[0], w[1], w[2])

    def _msg_scaled_imu(self):
        st = self.fw.status
        acc = [int(round(v / hal.STANDARD_GRAVITY_M_S2 * 1000)) for v in st.accel_m_s2]  # mG
        gyr = [int(round(v * 1000)) for v in st.gyro_rad_s]                             # mrad/s
        mag = [int(round(v * 1000)) for v in st.mag_gauss]                              # mgauss
        return M.MAVLink_scaled_imu_message(self._boot_ms(), *acc, *gyr, *mag)

    def _msg_distance_sensor(self):
        st = self.fw.status
        cm = 0 if math.isnan(st.sonar_m) else int(round(st.sonar_m * 100))
        return M.MAVLink_distance_sensor_message(
            self._boot_ms(), int(hal.SONAR_MIN_IN * hal.INCH_M * 100), int(hal.SONAR_MAX_IN * hal.INCH_M * 100),
            cm, M.MAV_DISTANCE_SENSOR_ULTRASOUND, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 255)

    def _msg_rc_channels(self):
        ch = list(self.fw.rc_channels_us()) + [0] * 18
        return M.MAVLink_rc_channels_message(self._boot_ms(), 8, *ch[:18], 255)

    def _msg_servo_output_raw(self):
        pwm = list(self.fw.status.pwm_us) + [0] * 4
        return M.MAVLink_servo_output_raw_message((self._boot_ms() * 1000) & 0xFFFFFFFF, 0, *pwm[:8])

    def _msg_system_time(self):
        # The APM has no real-time clock and no GPS here: Unix time unknown (0).
        return M.MAVLink_system_time_message(0, self._boot_ms())

