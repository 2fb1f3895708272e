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

Nothing a packet carries may crash, stall or flip the vehicle:

* every field is checked before use (finite, in range, integral where it
  must be); a command with a bad field is DENIED and says which field;
* a handler that still raises is contained: counted in ``faults`` (per
  message type), reported in a STATUSTEXT (at most one a second per type) and
  the loop goes on;
* the work per tick is bounded: at most ``RX_BYTES_PER_TICK`` bytes are
  parsed and ``RX_BUDGET_PER_TICK`` cost units of messages handled per tick;
  the rest waits in bounded buffers (the oldest dropped and counted when
  full), so a flood of any kind delays messages instead of the loop.
  Costs are counted, not timed, so lockstep runs stay deterministic.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from typing import Callable

from flightmath.mavlink_codec import make_codec, mavlink
from flightmath.params import ConfigError
from flightmath.quaternion import NORM_TOLERANCE_SETPOINT, to_euler, unit_or_none
from firmware_sim import hal

from . import param_table
from .config import MODE_GUIDED_NOGPS
from .safety import DISARM_FORCE_MAGIC
from .sensors import RC_KEEP, RC_RELEASE
from .loop import Firmware
from .param_table import ParamStore

M = mavlink

# Per-tick receive budget.  A 57600-baud radio delivers ~58 B a tick; TCP can
# deliver megabytes.  512 B (9x the radio) of garbage parse in ~0.25 ms, a message in ~12 us.
RX_BYTES_PER_TICK = 512
RX_BYTES_BUFFERED = 64 * 1024    # beyond this the oldest unparsed bytes are dropped
RX_QUEUE_LEN = 256               # parsed messages waiting; the oldest dropped beyond
RX_BUDGET_PER_TICK = 16          # cost units handled per tick
RX_COST = {"PARAM_SET": 4}       # a parameter change rebuilds tables and answers; others 1
SETPOINT_LOG_KEPT = 4096         # (sender ms, applied ms) pairs kept for the latency log
FAULT_REPORT_S = 1.0             # one STATUSTEXT a second per fault source, at most
F32_MAX = 3.4028234663852886e38
UINT16_MAX = 65535
STATUSTEXT_CHUNKS = 4           # a long text: at most 199 characters
PWM_OVERRIDE_US = (800, 2200)    # an RC override channel outside this (and not 0/65535) is refused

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
        self.rate_hz = firmware.params.loop_rate_hz
        self.intervals: dict[str, int] = {}   # message name -> ticks (absent: off)
        for name, hz in DEFAULT_RATES_HZ.items():
            self.intervals[name] = self._ticks(hz)
        self.counters: Counter = Counter()
        self.faults: Counter = Counter()       # message type (or sender) -> handler exceptions
        self.last_fault = ""
        # (time_boot_ms the sender gave, boot ms when applied) per accepted
        # setpoint; a ring of SETPOINT_LOG_KEPT (the emulator's LatencyLog
        # drains it every tick; nothing else reads it), so it stays small.
        self.setpoint_log: deque = deque(maxlen=SETPOINT_LOG_KEPT)
        self._out: list[bytes] = []
        self._said = 0
        self._setpoint_reported = False
        self._param_queue: deque[int] = deque()
        self._rx_bytes = bytearray()
        self._rx_msgs: deque = deque()
        self._params_dirty = False
        self._text_id = 0
        self._reported: dict[str, int] = {}   # fault/warning key -> tick of its last STATUSTEXT
        self._handlers: dict[str, Callable] = {
            "HEARTBEAT": self._on_heartbeat, "TIMESYNC": self._on_timesync,
            "COMMAND_LONG": self._on_command_long, "SET_MODE": self._on_set_mode,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "RC_CHANNELS_OVERRIDE": self._on_rc_channels_override,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read, "PARAM_SET": self._on_param_set,
        }
        self._senders: dict[str, Callable] = {
            "HEARTBEAT": self._msg_heartbeat, "SYS_STATUS": self._msg_sys_status,
            "ATTITUDE": self._msg_attitude, "ATTITUDE_QUATERNION": self._msg_attitude_quaternion,
            "SCALED_IMU": self._msg_scaled_imu, "DISTANCE_SENSOR": self._msg_distance_sensor,
            "RC_CHANNELS": self._msg_rc_channels, "SERVO_OUTPUT_RAW": self._msg_servo_output_raw,
            "SYSTEM_TIME": self._msg_system_time,
        }
        if store.boot_problem:
            # Loud: the vehicle flies, but not on the values its owner saved.
            self._statustext(M.MAV_SEVERITY_CRITICAL, store.boot_problem)
            self.fw.say(store.boot_problem)

    @property
    def handled_types(self) -> tuple[str, ...]:
        """The message types this endpoint acts on (the fuzz test drives each)."""
        return tuple(self._handlers)

    @property
    def rx_backlog(self) -> tuple[int, int]:
        """(unparsed bytes, parsed messages) waiting for a later tick's budget."""
        return len(self._rx_bytes), len(self._rx_msgs)

    def _ticks(self, hz: float) -> int:
        return max(1, round(self.rate_hz / hz))

    # ------------------------------------------------------------ receive
    def receive(self, data: bytes) -> None:
        """Take what the UART delivered this tick and do this tick's share of the work."""
        if data:
            self._rx_bytes += data
            excess = len(self._rx_bytes) - RX_BYTES_BUFFERED
            if excess > 0:       # keep the newest: a fresh setpoint matters, a stale one not
                del self._rx_bytes[:excess]
                self.counters["rx_bytes_dropped"] += excess
        if self._rx_bytes:
            chunk = bytes(self._rx_bytes[:RX_BYTES_PER_TICK])
            del self._rx_bytes[:RX_BYTES_PER_TICK]
            self._parse(chunk)
        budget = RX_BUDGET_PER_TICK
        while self._rx_msgs and budget > 0:
            msg = self._rx_msgs.popleft()
            kind = msg.get_type()
            cost = RX_COST.get(kind, 1)
            budget -= cost
            self.counters["rx_handled"] += 1
            self.counters["rx_handled_cost"] += cost
            self._handle(kind, msg)
        if self._params_dirty:     # once a tick, however many PARAM_SETs came
            self._params_dirty = False
            self._guard("update_params", self.fw.update_params, self.store.params)

    def _parse(self, chunk: bytes) -> None:
        try:
            msgs = self.codec.parse_buffer(chunk) or []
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
            if kind not in self._handlers:
                self.counters["rx_unhandled"] += 1
                continue
            if len(self._rx_msgs) >= RX_QUEUE_LEN:
                self._rx_msgs.popleft()
                self.counters["rx_queue_dropped"] += 1
            self._rx_msgs.append(msg)

    def _handle(self, kind: str, msg) -> None:
        self._guard(kind, self._handlers[kind], msg)

    def _guard(self, source: str, fn, *args) -> None:
        """Run ``fn``; an exception is counted and reported, never propagated."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 -- containment is the point
            self.faults[source] += 1
            self.counters["handler_faults"] += 1
            self.last_fault = f"{source}: {type(exc).__name__}: {exc}"
            self._warn(f"fault:{source}", M.MAV_SEVERITY_CRITICAL,
                       f"{source} fault {type(exc).__name__}: {exc}")

    def _warn(self, key: str, severity: int, text: str) -> None:
        """A STATUSTEXT, at most one per ``FAULT_REPORT_S`` per key (a bad sender
        must not be able to flood the link with our complaints about it)."""
        k = self.fw.tick_count
        last = self._reported.get(key)
        if last is None or k - last >= FAULT_REPORT_S * self.rate_hz:
            self._reported[key] = k
            self._statustext(severity, text)

    def _on_heartbeat(self, msg) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            self.fw.gcs_heartbeat()

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0 and _integral(msg.ts1, -2**63, 2**63 - 1) is not None:
            # A request: answer with our boot time, echo theirs.
            self._send(M.MAVLink_timesync_message(self._boot_ns(), msg.ts1))

    def _on_command_long(self, msg) -> None:
        cmd = msg.command
        result, detail = M.MAV_RESULT_UNSUPPORTED, 0
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result, detail = self._arm_disarm(msg.param1, msg.param2)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            base, custom = _integral(msg.param1, 0, 255), _integral(msg.param2, 0, 2**32 - 1)
            if base is None:
                result = self._bad_command(cmd, "param1", msg.param1, "int 0..255")
            elif custom is None:
                result = self._bad_command(cmd, "param2", msg.param2, "a mode number")
            else:
                result = self._set_mode(base, custom)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = _integral(msg.param1, 0, 2**24 - 1)
            if msg_id is None:
                result = self._bad_command(cmd, "param1", msg.param1, "a message id")
            elif not _finite(msg.param2):
                result = self._bad_command(cmd, "param2", msg.param2, "finite us")
            else:
                result = self._set_interval(msg_id, msg.param2)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _integral(msg.param1, 0, 2**24 - 1)
            if msg_id is None:
                result = self._bad_command(cmd, "param1", msg.param1, "a message id")
            else:
                result = self._request_message(msg_id)
        self._send(M.MAVLink_command_ack_message(cmd, result, 0, detail, msg.get_srcSystem(),
                                                 msg.get_srcComponent()))

    def _bad_command(self, cmd: int, field: str, value, want: str) -> int:
        """DENIED, counted, and said (STATUSTEXT's 50 characters: field first)."""
        self.counters["commands_invalid"] += 1
        shown = f"{value:.6g}" if isinstance(value, float) else repr(value)
        self._warn(f"cmd:{cmd}", M.MAV_SEVERITY_WARNING, f"CMD {cmd} refused: {field}={shown} not {want}")
        return M.MAV_RESULT_DENIED

    def _arm_disarm(self, arm: float, force: float) -> tuple[int, int]:
        if arm == 1.0:
            if self.fw.armed:
                return M.MAV_RESULT_ACCEPTED, 0
            reasons = self.fw.arm()
            if reasons:
                return M.MAV_RESULT_DENIED, _arm_reason_code(reasons[0])
            return M.MAV_RESULT_ACCEPTED, 0
        if arm == 0.0:
            # As ArduCopter: a disarm in flight is a free fall; only when landed,
            # or with the force magic number in param2.
            refused = self.fw.disarm_request(force=force == DISARM_FORCE_MAGIC)
            return (M.MAV_RESULT_DENIED, 0) if refused else (M.MAV_RESULT_ACCEPTED, 0)
        self._bad_command(M.MAV_CMD_COMPONENT_ARM_DISARM, "param1", arm, "0 or 1")
        return M.MAV_RESULT_DENIED, 0

    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED if self.fw.set_mode(custom_mode) else M.MAV_RESULT_DENIED

    def _on_set_mode(self, msg) -> None:
        base, custom = _integral(msg.base_mode, 0, 255), _integral(msg.custom_mode, 0, 2**32 - 1)
        if base is not None and custom is not None:
            self._set_mode(base, custom)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        name = next((n for n, i in MESSAGE_IDS.items() if i == msg_id), None)
        if name is None or not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED
        if interval_us < 0:
            self.intervals.pop(name, None)
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(name)
            if hz:
                self.intervals[name] = self._ticks(hz)
            else:
                self.intervals.pop(name, None)
        else:
            # Anything slower than once an hour is as good as an hour.
            self.intervals[name] = self._ticks(1e6 / min(interval_us, 3.6e9))
        return M.MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        name = next((n for n, i in MESSAGE_IDS.items() if i == msg_id), None)
        if name is None:
            return M.MAV_RESULT_DENIED
        self._send(self._senders[name]())
        return M.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg) -> None:
        stream, rate = _integral(msg.req_stream_id, 0, 255), _integral(msg.req_message_rate, 0, 65535)
        if stream is None or rate is None:
            return
        groups = STREAMS if stream == M.MAV_DATA_STREAM_ALL else {stream: STREAMS.get(stream, ())}
        for names in groups.values():
            for name in names:
                if msg.start_stop and rate > 0:
                    self.intervals[name] = self._ticks(rate)
                else:
                    self.intervals.pop(name, None)

    def _on_set_attitude_target(self, msg) -> None:
        q = tuple(msg.q)[:4] if len(msg.q) >= 4 else (math.nan,) * 4
        fields = (*q, msg.thrust, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if not all(map(_finite, fields)):
            self._reject_setpoint("non-finite field")
            return
        if unit_or_none(q, NORM_TOLERANCE_SETPOINT) is None:
            self._reject_setpoint(f"quaternion norm {math.sqrt(sum(v * v for v in q)):.4f}")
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
        lo, hi = PWM_OVERRIDE_US
        channels = [_integral(getattr(msg, f"chan{i}_raw"), 0, UINT16_MAX)
                    for i in range(1, hal.RC_CHANNELS + 1)]
        bad = [(i + 1, v) for i, v in enumerate(channels)
               if v is None or not (v in (RC_RELEASE, RC_KEEP) or lo <= v <= hi)]
        if bad:
            self.counters["rc_override_rejected"] += 1
            self._warn("rc_override", M.MAV_SEVERITY_WARNING,
                       f"RC override refused: chan{bad[0][0]} = {bad[0][1]} "
                       f"not {RC_RELEASE}, {RC_KEEP} or {lo}..{hi}")
            return
        self.fw.rc_override(channels)

    # ----------------------------------------------------------- parameters
    def _on_param_request_list(self, msg) -> None:
        self._param_queue = deque(range(len(param_table.NAMES)))

    def _on_param_request_read(self, msg) -> None:
        name = _text(msg.param_id)
        index = _integral(msg.param_index, -1, 2**15 - 1)
        if index is None:
            return
        if index >= 0:
            if index < len(param_table.NAMES):
                self._send(self._param_value(index))
        elif name in param_table.NAMES:
            self._send(self._param_value(param_table.NAMES.index(name)))

    def _on_param_set(self, msg) -> None:
        name = _text(msg.param_id)
        if name not in param_table.NAMES:
            self._warn("param:unknown", M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown {name[:30]!r}")
            return
        value = msg.param_value
        try:
            if param_table.get(self.store.params, name) != value:
                self.store.set(name, float(value))
                self._params_dirty = True
        except (ConfigError, ValueError, TypeError) as exc:
            self.counters["param_set_refused"] += 1
            self._warn(f"param:{name}", M.MAV_SEVERITY_WARNING,
                       f"PARAM_SET {name}: {getattr(exc, 'problem', exc)}")
        # Always answer with the value now in force (the ArduPilot convention).
        self._send(self._param_value(param_table.NAMES.index(name)))

    def _param_value(self, index: int):
        name = param_table.NAMES[index]
        return M.MAVLink_param_value_message(name.encode(), param_table.get(self.store.params, name),
                                             M.MAV_PARAM_TYPE_REAL32, len(param_table.NAMES), index)

    # ------------------------------------------------------------- transmit
    def transmit(self) -> bytes:
        k = self.fw.tick_count
        if k % self._ticks(1.0) == 0:
            self._guard("HEARTBEAT out", self._send_new, self._msg_heartbeat)
        for name, every in self.intervals.items():
            if k % every == 0:
                self._guard(f"{name} out", self._send_new, self._senders[name])
        # A parameter list trickles out a few per tick so it cannot starve
        # the telemetry the flow pipeline needs.
        for _ in range(min(2, len(self._param_queue))):
            self._send(self._param_value(self._param_queue.popleft()))
        st = self.fw.status
        if self._said < st.messages_total:
            new = min(st.messages_total - self._said, len(st.messages))  # older ones are gone
            for text in list(st.messages)[len(st.messages) - new:]:
                self._statustext(M.MAV_SEVERITY_INFO, text)
            self._said = st.messages_total
        out, self._out = b"".join(self._out), []
        return out

    def _send_new(self, make) -> None:
        self._send(make())

    def _send(self, msg) -> None:
        self._out.append(self.codec.encode(msg))
        self.counters["tx_packets"] += 1

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; a text longer than its 50 bytes goes as MAVLink 2 chunks
        (one ``id``, ``chunk_seq`` 0, 1, ...; the chunk shorter than 50 ends it),
        so a refusal's whole reason arrives.  At most STATUSTEXT_CHUNKS chunks."""
        raw = text.encode("ascii", "replace")
        if len(raw) <= 50:
            self._send(M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        raw = raw[:50 * STATUSTEXT_CHUNKS - 1]
        for seq, i in enumerate(range(0, len(raw) + 1, 50)):
            self._send(M.MAVLink_statustext_message(severity, raw[i:i + 50], self._text_id, seq))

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
                   | M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER | M.MAV_SYS_STATUS_AHRS)
        healthy = 0
        for ok, bit in ((self.fw.status.estimate_ok, M.MAV_SYS_STATUS_AHRS),
                        (h.imu_ok, M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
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
        w = [_f32(v) for v in st.gyro_rad_s - st.bias_rad_s]
        return M.MAVLink_attitude_message(self._boot_ms(), r, p, y, w[0], w[1], w[2])

    def _msg_attitude_quaternion(self):
        st = self.fw.status
        q, w = st.q, [_f32(v) for v in st.gyro_rad_s - st.bias_rad_s]
        return M.MAVLink_attitude_quaternion_message(self._boot_ms(), q[0], q[1], q[2], q[3],
                                                     w[0], w[1], w[2])

    def _msg_scaled_imu(self):
        st = self.fw.status
        acc = [_int16(v / hal.STANDARD_GRAVITY_M_S2 * 1000) for v in st.accel_m_s2]  # mG
        gyr = [_int16(v * 1000) for v in st.gyro_rad_s]                             # mrad/s
        mag = [_int16(v * 1000) for v in st.mag_gauss]                              # mgauss
        return M.MAVLink_scaled_imu_message(self._boot_ms(), *acc, *gyr, *mag)

    def _msg_distance_sensor(self):
        st = self.fw.status
        cm = 0 if math.isnan(st.sonar_m) else int(round(st.sonar_m * 100))
        return M.MAVLink_distance_sensor_message(
            self._boot_ms(), int(hal.SONAR_MIN_IN * hal.INCH_M * 100), int(hal.SONAR_MAX_IN * hal.INCH_M * 100),
            cm, M.MAV_DISTANCE_SENSOR_ULTRASOUND, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 255)

    def _msg_rc_channels(self):
        ch = list(self.fw.rc_channels_us()) + [0] * 18
        return M.MAVLink_rc_channels_message(self._boot_ms(), hal.RC_CHANNELS, *ch[:18], 255)

    def _msg_servo_output_raw(self):
        pwm = list(self.fw.status.pwm_us) + [0] * 4
        return M.MAVLink_servo_output_raw_message((self._boot_ms() * 1000) & 0xFFFFFFFF, 0, *pwm[:8])

    def _msg_system_time(self):
        # The APM has no real-time clock and no GPS here: Unix time unknown (0).
        return M.MAVLink_system_time_message(0, self._boot_ms())



def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _integral(v, lo: int, hi: int) -> int | None:
    """``v`` as an int if it is a whole number in ``lo..hi`` (floats from a
    COMMAND_LONG included), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    if isinstance(v, float) and not (math.isfinite(v) and v.is_integer()):
        return None
    return int(v) if lo <= v <= hi else None


def _text(v) -> str:
    """A char[] field as text (pymavlink gives str or bytes), NULs stripped."""
    if isinstance(v, (bytes, bytearray)):
        v = v.decode("ascii", "replace")
    return v.split("\x00", 1)[0] if isinstance(v, str) else ""


def _f32(v: float) -> float:
    """A value in a float field: within float32 (struct refuses more); NaN stays NaN."""
    return max(-F32_MAX, min(F32_MAX, float(v))) if math.isfinite(v) else float(v)


def _int16(v: float) -> int:
    """A telemetry value in an int16 field: saturated, and 0 for NaN."""
    if not math.isfinite(v):
        return 0 if math.isnan(v) else (hal.INT16_MAX if v > 0 else hal.INT16_MIN)
    return max(hal.INT16_MIN, min(hal.INT16_MAX, int(round(v))))
