"""The vehicle client: the ground station's MAVLink session with one vehicle.

Layers (STYLE.md, "the link in layers"): a byte transport
(:mod:`.transport`), the codec (:func:`flightmath.mavlink_codec.make_codec`,
driven with ``parse_buffer`` / ``pack``, never ``mavutil.recv_match``), and this
client, which owns two threads:

* the *reader* reads bytes, parses them and dispatches each message: link
  statistics, ``.tlog``, latest message per type, HEARTBEAT (mode, armed),
  STATUSTEXT log, COMMAND_ACK and PARAM_VALUE waiters, TIMESYNC (answers the
  vehicle's requests, feeds our clock estimate) and ATTITUDE_QUATERNION into the
  telemetry buffer, then calls the listeners;
* the *ticker* sends the GCS HEARTBEAT (1 Hz) and TIMESYNC requests (2 Hz) and
  flushes the tlog.

Blocking helpers (``command_long``, ``arm``, ``set_mode``, ``fetch_params``,
``set_param``, ``wait_heartbeat``) run in the caller's thread and wait on a
condition the reader signals.  Everything public is thread-safe.

The reader never dies of bad input: garbage becomes BAD_DATA (counted); an
exception in a handler or a listener is logged and counted in ``errors`` and the
loop goes on.  The transport never raises once open (a serial port that
vanishes is reopened in the background; see :mod:`.transport`).

``clock`` (default ``time.monotonic``) stamps everything on the host side; the
waits are real time, so it must advance like a real clock.  The wall clock is
read only for tlog stamps and the signing timestamp.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
import time

import numpy as np
from pymavlink import mavutil

from flightmath.mavlink_codec import make_codec, mavlink, signing_timestamp

from .stats import LinkReport, LinkStats
from .telemetry import AttitudeBuffer
from .timesync import TimeSync
from .tlog import TlogWriter
from .transport import DEFAULT_BAUD, SerialTransport, open_transport

log = logging.getLogger(__name__)

MODE_NUMBERS = {name: number for number, name in mavutil.mode_mapping_acm.items()}

# What the flow pipeline needs from the vehicle, in Hz.
DEFAULT_STREAM_RATES_HZ = {
    "ATTITUDE_QUATERNION": 50.0,   # attitude + gyro for derotation, time-aligned to frames
    "DISTANCE_SENSOR": 20.0,       # sonar height
    "SCALED_IMU": 10.0,            # raw accel/gyro/mag for monitoring
    "SYS_STATUS": 1.0,             # battery, sensor health
    "SERVO_OUTPUT_RAW": 5.0,       # motor outputs (live telemetry; the b identification)
}
PARAM_INDEX_NONE = 65535  # PARAM_VALUE answering a PARAM_SET carries index -1


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return f"{entry.name} ({command})" if entry is not None else f"MAV_CMD {command}"


def message_id(msg: int | str) -> int:
    if isinstance(msg, str):
        name = msg.upper()
        for mid, cls in mavlink.mavlink_map.items():
            if cls.msgname == name:
                return mid
        raise ValueError(f"unknown MAVLink message name {msg!r}")
    if msg not in mavlink.mavlink_map:
        raise ValueError(f"unknown MAVLink message id {msg}")
    return int(msg)


def _next_deadline(deadline: float, period: float, now: float) -> float:
    """Absolute schedule ``t0 + k period``; re-anchored at ``now`` after a stall."""
    deadline += period
    return deadline if deadline > now else now + period


@dataclasses.dataclass(frozen=True)
class VehicleState:
    """What the vehicle's latest HEARTBEAT said."""
    t_host_s: float
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode_name(self) -> str:
        return mavutil.mode_mapping_acm.get(self.custom_mode, f"Mode({self.custom_mode})")


class VehicleClient:
    def __init__(self, connection_string: str | None = None, *, system_id: int = 255,
                 component_id: int = 190, target_system: int = 1, target_component: int = 1,
                 key: bytes | None = None, tlog_path=None, clock=time.monotonic,
                 wall_time=time.time, transport=None, baud: int | None = None,
                 heartbeat_hz: float = 1.0, timesync_hz: float = 2.0, ticker: bool = True,
                 telemetry_capacity: int = 256):
        if transport is None:
            if connection_string is None:
                raise ValueError("VehicleClient needs a connection string or a transport")
            # The transport's timeouts and reopen intervals are wall-clock
            # matters even when the client's own clock is a simulated one.
            transport = open_transport(connection_string)
        self.system_id, self.component_id = system_id, component_id
        self.target_system, self.target_component = target_system, target_component
        self._clock = clock
        self._transport = transport
        ts0 = signing_timestamp(wall_time()) if key is not None else 0
        # Separate codecs for each direction: packing (any thread, under the send
        # lock) and parsing (reader thread) never share sequence or signing state.
        self._tx_codec = make_codec(system_id, component_id, key, initial_timestamp=ts0)
        self._rx_codec = make_codec(system_id, component_id, key, initial_timestamp=ts0)
        try:
            self._tlog = TlogWriter(tlog_path, clock=clock, wall_time_us=lambda: int(
                wall_time() * 1e6)) if tlog_path else None
        except OSError:
            transport.close()
            raise
        if baud is None:
            baud = transport.baud if isinstance(transport, SerialTransport) else DEFAULT_BAUD
        self._t0 = self._last_stamp = clock()

        self._cond = threading.Condition(threading.RLock())   # guards all state below
        self._send_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self._stats = LinkStats(baud)
        self._timesync = TimeSync()
        self._telemetry = AttitudeBuffer(self._timesync, capacity=telemetry_capacity)
        self._latest: dict[str, tuple[float, object]] = {}
        self._state: VehicleState | None = None
        self._heartbeats = 0
        self._statustext = collections.deque(maxlen=256)
        self._text_chunks: dict[int, list[str]] = {}    # STATUSTEXT id -> chunks so far
        self._ack_serial: dict[int, int] = {}
        self._ack_result: dict[int, int] = {}
        self._params: dict[str, float] = {}
        self._param_types: dict[str, int] = {}
        self._param_serial: dict[str, int] = {}
        self._param_by_index: dict[int, str] = {}
        self._param_count: int | None = None
        self._param_values = 0
        self._rx_done = 0                  # bytes read and fully dispatched
        self._listeners: list = []
        self.errors = 0
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat, "STATUSTEXT": self._on_statustext,
            "COMMAND_ACK": self._on_command_ack, "PARAM_VALUE": self._on_param_value,
            "TIMESYNC": self._on_timesync, "ATTITUDE_QUATERNION": self._on_attitude,
        }
        self._heartbeat_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else None
        self._timesync_period = 1.0 / timesync_hz if timesync_hz > 0 else None
        self._next_hb = self._next_ts = -math.inf        # due at once
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)
        self._ticker = (threading.Thread(target=self._tick_loop, name="mavlink-ticker", daemon=True)
                        if ticker else None)
        self._reader.start()
        if self._ticker is not None:
            self._ticker.start()

    # -- lifecycle ------------------------------------------------------------------
    def close(self) -> None:
        """Stop both threads, then close the transport and the tlog. Idempotent."""
        self._stop.set()
        for t in (self._reader, self._ticker):
            if t is not None and t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._transport.close()
        if self._tlog is not None:
            self._tlog.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def now_s(self) -> float:
        """Host time on the client's clock (what the telemetry queries take)."""
        return self._clock()

    @property
    def transport(self):
        return self._transport

    # -- sending --------------------------------------------------------------------
    def send(self, msg) -> None:
        """Pack and write one message (any thread)."""
        with self._send_lock:
            codec = self._tx_codec
            buf = codec.encode(msg)   # packs, signs and advances the sequence number
            codec.total_packets_sent += 1
            codec.total_bytes_sent += len(buf)
            self._transport.write(buf)
            if self._tlog is not None:
                self._tlog.write(buf)
        now = self._clock()
        with self._cond:
            self._stats.on_tx_bytes(now, len(buf))

    @property
    def tx_bytes(self) -> int:
        """Bytes handed to the transport so far (a lockstep ack carries this)."""
        counters = getattr(self._transport, "counters", None)
        return counters.bytes_written if counters is not None else self._tx_codec.total_bytes_sent

    def wait_rx_bytes(self, total: int, timeout_s: float = 10.0) -> None:
        """Block until ``total`` bytes have been read *and handled* (wall-clock
        timeout; TimeoutError naming the shortfall).  In lockstep the emulator
        says how many it delivered; this makes the telemetry complete up to there."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._rx_done < total:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"link: {total - self._rx_done} of the {total} B the "
                                       f"vehicle side delivered never arrived")
                self._cond.wait(remaining)

    def service(self) -> float | None:
        """Send the heartbeat and TIMESYNC request if due on the client's clock;
        returns when the next one is due (None: both off).  The ticker thread
        calls it; a client built with ``ticker=False`` (lockstep, whose clock
        only moves in steps) has its loop call it instead."""
        now = self._clock()
        if self._heartbeat_period is not None and now >= self._next_hb:
            self.send_heartbeat()
            self._next_hb = _next_deadline(self._next_hb, self._heartbeat_period, now)
        if self._timesync_period is not None and now >= self._next_ts:
            self.send_timesync_request()
            self._next_ts = _next_deadline(self._next_ts, self._timesync_period, now)
        due = [t for t, p in ((self._next_hb, self._heartbeat_period),
                              (self._next_ts, self._timesync_period)) if p is not None]
        return min(due) if due else None

    def send_heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def send_timesync_request(self) -> None:
        with self._cond:
            ts1 = self._timesync.make_request(self._clock())
        self.send(mavlink.MAVLink_timesync_message(0, ts1))

    def send_attitude_setpoint(self, q, thrust_0_1: float, body_rates=None,
                               t_ref_vehicle_s: float | None = None) -> None:
        """SET_ATTITUDE_TARGET: attitude ``q`` (w, x, y, z, body->NED) and thrust in [0, 1].

        With ``body_rates`` None the rate fields are flagged ignored; otherwise
        they are feed-forward body rates in rad/s.  ``t_ref_vehicle_s`` goes in
        ``time_boot_ms``: the vehicle time of the camera frame this setpoint
        answers, so the vehicle side can measure the whole loop's latency (the
        field is the sender's timestamp; ArduPilot does not use it).
        """
        q = np.asarray(q, dtype=float)
        norm = float(np.linalg.norm(q)) if q.shape == (4,) else float("nan")
        if not math.isfinite(norm) or norm < 1e-6:
            raise ValueError(f"attitude setpoint must be a finite non-zero quaternion, got {q!r}")
        if not (math.isfinite(thrust_0_1) and 0.0 <= thrust_0_1 <= 1.0):
            raise ValueError(f"thrust must be in [0, 1], got {thrust_0_1!r}")
        if body_rates is None:
            mask = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
            rates = (0.0, 0.0, 0.0)
        else:
            rates = tuple(float(r) for r in body_rates)
            if len(rates) != 3 or not all(math.isfinite(r) for r in rates):
                raise ValueError(f"body_rates must be 3 finite rad/s values, got {body_rates!r}")
            mask = 0
        q = q / norm
        t_ms = (int(round(t_ref_vehicle_s * 1000.0)) if t_ref_vehicle_s is not None
                else int((self._clock() - self._t0) * 1000.0)) & 0xFFFFFFFF
        self.send(mavlink.MAVLink_set_attitude_target_message(
            t_ms, self.target_system, self.target_component, mask, [float(v) for v in q],
            rates[0], rates[1], rates[2], float(thrust_0_1)))

    # -- commands -------------------------------------------------------------------
    def command_long(self, command: int, params=(), *, timeout_s: float = 1.0,
                     retries: int = 3, wait: bool = True) -> int | None:
        """Send COMMAND_LONG and return the MAV_RESULT of its COMMAND_ACK.

        Up to ``1 + retries`` attempts, each waiting ``timeout_s``; attempt ``k``
        carries ``confirmation = k``.  An IN_PROGRESS ack restarts the wait without
        resending.  ``TimeoutError`` names the command if no ack arrives.
        ``wait=False`` sends once and returns None at once: for a caller that
        watches the vehicle's state for the effect and repeats (the flight loop).
        """
        params = [float(p) for p in params]
        if len(params) > 7:
            raise ValueError(f"{command_name(command)}: COMMAND_LONG takes 7 params, got "
                             f"{len(params)}")
        params += [0.0] * (7 - len(params))
        if not wait:
            self.send(mavlink.MAVLink_command_long_message(
                self.target_system, self.target_component, command, 0, *params))
            return None
        with self._command_lock:
            for attempt in range(retries + 1):
                with self._cond:
                    marker = self._ack_serial.get(command, 0)
                self.send(mavlink.MAVLink_command_long_message(
                    self.target_system, self.target_component, command, min(attempt, 255),
                    *params))
                deadline = self._clock() + timeout_s
                with self._cond:
                    while True:
                        if self._ack_serial.get(command, 0) > marker:
                            marker = self._ack_serial[command]
                            result = self._ack_result[command]
                            if result != mavlink.MAV_RESULT_IN_PROGRESS:
                                return result
                            deadline = self._clock() + timeout_s
                        remaining = deadline - self._clock()
                        if remaining <= 0:
                            break
                        self._cond.wait(remaining)
        raise TimeoutError(f"{command_name(command)}: no COMMAND_ACK from system "
                           f"{self.target_system} after {retries + 1} attempts of "
                           f"{timeout_s:g} s each")

    def arm(self, *, force: bool = False, timeout_s: float = 1.0, retries: int = 3,
            wait: bool = True) -> int | None:
        return self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                 [1, 21196 if force else 0], timeout_s=timeout_s, retries=retries,
                                 wait=wait)

    def disarm(self, *, force: bool = False, timeout_s: float = 1.0, retries: int = 3,
               wait: bool = True) -> int | None:
        return self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                 [0, 21196 if force else 0], timeout_s=timeout_s, retries=retries,
                                 wait=wait)

    def set_mode(self, mode: str | int, *, timeout_s: float = 1.0, retries: int = 3,
                 wait: bool = True) -> int | None:
        """MAV_CMD_DO_SET_MODE with an ArduCopter mode name ("ALT_HOLD") or number."""
        if isinstance(mode, str):
            number = MODE_NUMBERS.get(mode.strip().upper())
            if number is None:
                raise ValueError(f"unknown ArduCopter mode {mode!r}; known: "
                                 + ", ".join(sorted(MODE_NUMBERS)))
        else:
            number = int(mode)
            if number < 0:
                raise ValueError(f"mode number must be non-negative, got {mode}")
        return self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                                 [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number],
                                 timeout_s=timeout_s, retries=retries, wait=wait)

    def ack_count(self, command: int) -> int:
        """How many COMMAND_ACKs of this command have come: for a caller that sent with
        ``wait=False`` and watches for the answer."""
        with self._cond:
            return self._ack_serial.get(command, 0)

    def request_message_interval(self, msg: int | str, hz: float, *, timeout_s: float = 1.0,
                                 retries: int = 3, wait: bool = True) -> int | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL; ``hz <= 0`` stops the message."""
        interval_us = int(round(1e6 / hz)) if hz > 0 else -1
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 [message_id(msg), interval_us], timeout_s=timeout_s,
                                 retries=retries, wait=wait)

    def request_streams(self, rates_hz: dict | None = None, *, timeout_s: float = 1.0,
                        retries: int = 3, wait: bool = True) -> dict:
        """Ask for every stream in ``rates_hz`` (default: what the flow pipeline needs).

        Returns ``{name: MAV_RESULT or None}``; None means no ack after the
        retries (or, with ``wait=False``, not waited for).
        """
        out = {}
        for name, hz in (DEFAULT_STREAM_RATES_HZ if rates_hz is None else rates_hz).items():
            try:
                out[name] = self.request_message_interval(name, hz, timeout_s=timeout_s,
                                                          retries=retries, wait=wait)
            except TimeoutError:
                out[name] = None
        return out

    # -- parameters -----------------------------------------------------------------
    def fetch_params(self, timeout_s: float = 30.0, *, gap_s: float = 0.3,
                     batch: int = 40) -> dict[str, float]:
        """The vehicle's full parameter list ``{name: value}`` in index order.

        PARAM_REQUEST_LIST, then whenever the stream pauses for ``gap_s``, the
        missing indices are asked for one by one with PARAM_REQUEST_READ (up to
        ``batch`` per pause), so a lossy link still completes.  ``TimeoutError``
        says how many are missing after ``timeout_s``.
        """
        with self._cond:
            self._param_by_index = {}
            self._param_count = None
            seen = self._param_values
        self.send(mavlink.MAVLink_param_request_list_message(self.target_system,
                                                             self.target_component))
        start = last_progress = last_request = self._clock()
        while True:
            with self._cond:
                if self._param_values == seen:
                    self._cond.wait(0.05)
                count, by_index = self._param_count, self._param_by_index
                missing = (sorted(set(range(count)) - by_index.keys())
                           if count is not None else None)
                if missing == []:
                    return {by_index[i]: self._params[by_index[i]] for i in range(count)}
                progressed, seen = self._param_values != seen, self._param_values
            now = self._clock()
            if progressed:
                last_progress = now
            if now - start > timeout_s:
                what = (f"{count - len(missing)}/{count} received, missing indices "
                        f"{missing[:20]}{'...' if len(missing) > 20 else ''}"
                        if count is not None else "no PARAM_VALUE received")
                raise TimeoutError(f"fetch_params: incomplete after {timeout_s:g} s: {what}")
            if now - last_progress >= gap_s and now - last_request >= gap_s:
                if missing is None:
                    self.send(mavlink.MAVLink_param_request_list_message(
                        self.target_system, self.target_component))
                else:
                    for index in missing[:batch]:
                        self.send(mavlink.MAVLink_param_request_read_message(
                            self.target_system, self.target_component, b"", index))
                last_request = now

    def set_param(self, name: str, value: float, *, timeout_s: float = 1.0, retries: int = 3,
                  param_type: int | None = None) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the vehicle's value."""
        raw = name.encode("ascii")
        if not 0 < len(raw) <= 16:
            raise ValueError(f"parameter name {name!r} must be 1..16 ASCII characters")
        with self._cond:
            ptype = param_type or self._param_types.get(name, mavlink.MAV_PARAM_TYPE_REAL32)
        for _ in range(retries + 1):
            with self._cond:
                marker = self._param_serial.get(name, 0)
            self.send(mavlink.MAVLink_param_set_message(self.target_system, self.target_component,
                                                        raw, float(value), ptype))
            deadline = self._clock() + timeout_s
            with self._cond:
                while self._param_serial.get(name, 0) <= marker:
                    remaining = deadline - self._clock()
                    if remaining <= 0:
                        break
                    self._cond.wait(remaining)
                else:
                    return self._params[name]
        raise TimeoutError(f"set_param {name}={value}: no PARAM_VALUE echo after "
                           f"{retries + 1} attempts of {timeout_s:g} s each")

    @property
    def params(self) -> dict[str, float]:
        """Every parameter value seen so far."""
        with self._cond:
            return dict(self._params)

    # -- state queries --------------------------------------------------------------
    def wait_heartbeat(self, timeout_s: float = 5.0) -> VehicleState:
        """Wait for the next HEARTBEAT from the target vehicle."""
        deadline = self._clock() + timeout_s
        with self._cond:
            n = self._heartbeats
            while self._heartbeats == n:
                remaining = deadline - self._clock()
                if remaining <= 0:
                    raise TimeoutError(f"no HEARTBEAT from system {self.target_system} "
                                       f"component {self.target_component} in {timeout_s:g} s")
                self._cond.wait(remaining)
            return self._state

    @property
    def vehicle_state(self) -> VehicleState | None:
        with self._cond:
            return self._state

    def latest(self, msg_type: str):
        """The newest message of a type (e.g. "SYS_STATUS") from any sender, or None."""
        with self._cond:
            entry = self._latest.get(msg_type.upper())
            return None if entry is None else entry[1]

    def latest_with_time(self, msg_type: str):
        """``(t_host_s received, message)`` or None."""
        with self._cond:
            return self._latest.get(msg_type.upper())

    def statustexts(self) -> list[tuple[float, int, str]]:
        """``[(t_host_s, severity, text), ...]``, oldest first (last 256)."""
        with self._cond:
            return list(self._statustext)

    def link_report(self) -> LinkReport:
        with self._cond:
            return self._stats.report(self._clock())

    @property
    def link_lost(self) -> bool:
        """Nothing heard for the stats' ``lost_after_s``: :attr:`vehicle_state`
        (mode, armed) is what the vehicle said before that, not what it is."""
        with self._cond:
            return self._stats.link_lost(self._clock())

    @property
    def timesync_synced(self) -> bool:
        with self._cond:
            return self._timesync.synced

    def vehicle_to_host_s(self, t_vehicle_s: float) -> float:
        with self._cond:
            return self._timesync.vehicle_to_host_s(t_vehicle_s)

    def host_to_vehicle_s(self, t_host_s: float) -> float:
        with self._cond:
            return self._timesync.host_to_vehicle_s(t_host_s)

    def attitude_at(self, t_host_s: float):
        """``(q, omega_rad_s)`` at a host instant, or None (see telemetry.AttitudeBuffer)."""
        with self._cond:
            return self._telemetry.attitude_at(t_host_s)

    def attitude_at_vehicle_s(self, t_vehicle_s: float):
        """``(q, omega_rad_s)`` at a vehicle boot time (frames that carry one,
        as the SITL video does, need no clock mapping at all)."""
        with self._cond:
            return self._telemetry.at_vehicle_time(t_vehicle_s)

    def wait_attitude_at_vehicle_s(self, t_vehicle_s: float, timeout_s: float):
        """:meth:`attitude_at_vehicle_s`, waiting up to ``timeout_s`` (real time)
        for the telemetry that covers the instant (it may still be on the radio).
        Woken by each message the reader handles; ``timeout_s`` 0 does not wait."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                att = self._telemetry.at_vehicle_time(t_vehicle_s)
                remaining = deadline - time.monotonic()
                if att is not None or remaining <= 0.0:
                    return att
                self._cond.wait(remaining)

    def rate_increment_vehicle_s(self, t0_vehicle_s: float, t1_vehicle_s: float):
        """Body rotation between two vehicle times from the reported rates alone."""
        with self._cond:
            return self._telemetry.rate_increment(t0_vehicle_s, t1_vehicle_s)

    def attitude_increment(self, t0_host_s: float, t1_host_s: float):
        with self._cond:
            return self._telemetry.attitude_increment(t0_host_s, t1_host_s)

    def add_listener(self, callback) -> None:
        """``callback(msg, t_host_s)`` for every good message, called on the reader thread."""
        with self._cond:
            self._listeners = self._listeners + [callback]

    def remove_listener(self, callback) -> None:
        with self._cond:
            self._listeners = [c for c in self._listeners if c is not callback]

    # -- reader thread --------------------------------------------------------------
    def _read_loop(self) -> None:
        # Nothing may end this thread but close(): without it no heartbeat,
        # ack or parameter would ever be seen again.
        while not self._stop.is_set():
            try:
                self._read_once()
            except Exception:
                self.errors += 1
                log.exception("MAVLink reader iteration failed; going on")
                self._stop.wait(0.05)     # a persistent fault must not spin a core

    def _read_once(self) -> None:
        data = self._transport.read(4096, 0.05)
        if not data:
            return
        try:
            now = self._stamp()
            with self._cond:
                self._stats.on_rx_bytes(now, len(data))
            try:
                msgs = self._rx_codec.parse_buffer(data) or []
            except Exception:  # robust parsing should make this unreachable
                self.errors += 1
                log.exception("MAVLink parser failed on %d bytes", len(data))
                msgs = []
            for msg in msgs:
                try:
                    self._dispatch(msg, now)
                except Exception:
                    self.errors += 1
                    log.exception("handling %s failed", msg.get_type())
        finally:
            # Counted as handled whatever happened to them, so a lockstep
            # wait_rx_bytes never hangs on bytes that made a handler fail.
            with self._cond:
                self._rx_done += len(data)
                self._cond.notify_all()

    def _stamp(self) -> float:
        """The clock, or (if it raised) the last stamp it gave: bytes already
        read are handled either way."""
        try:
            self._last_stamp = self._clock()
        except Exception:
            self.errors += 1
            log.exception("client clock failed; stamping with the last good time")
        return self._last_stamp

    def _dispatch(self, msg, now: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            with self._cond:
                self._stats.on_bad_data()
            return
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf())
        reply = None
        with self._cond:
            self._stats.on_packet(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(), now)
            self._latest[mtype] = (now, msg)
            handler = self._handlers.get(mtype)
            if handler is not None:
                try:
                    reply = handler(msg, now)
                except Exception:       # the listeners and waiters still hear of it
                    self.errors += 1
                    log.exception("handling %s failed", mtype)
            self._cond.notify_all()
            listeners = self._listeners
        if reply is not None:          # sent outside the state lock (lock order)
            self.send(reply)
        for callback in listeners:
            try:
                callback(msg, now)
            except Exception:
                self.errors += 1
                log.exception("listener %r failed on %s", callback, mtype)

    def _from_target(self, msg) -> bool:
        return (msg.get_srcSystem() == self.target_system
                and msg.get_srcComponent() == self.target_component)

    def _on_heartbeat(self, msg, now):
        if not self._from_target(msg) or msg.type == mavlink.MAV_TYPE_GCS:
            return None
        self._state = VehicleState(now, msg.type, msg.autopilot, msg.base_mode, msg.custom_mode,
                                   msg.system_status)
        self._heartbeats += 1
        return None

    def _on_statustext(self, msg, now):
        """One text per STATUSTEXT, or per MAVLink 2 chunk series (same ``id``,
        ``chunk_seq`` 0, 1, ...; the chunk shorter than 50 ends it): the vehicle
        sends a long refusal reason that way."""
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        text_id, seq = getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0)
        if not text_id:
            self._statustext.append((now, msg.severity, text))
            return None
        parts = self._text_chunks.pop(text_id, None)
        if seq == 0:
            parts = [text]
        elif parts is not None and len(parts) == seq:
            parts.append(text)
        else:                               # a chunk lost: show what arrived, marked
            parts = (parts or []) + ["...", text]
        if len(text) < 50:
            self._statustext.append((now, msg.severity, "".join(parts)))
        else:
            while len(self._text_chunks) >= 16:     # senders that never finish
                self._text_chunks.pop(next(iter(self._text_chunks)))
            self._text_chunks[text_id] = parts
        return None

    def _on_command_ack(self, msg, now):
        if msg.target_system not in (0, self.system_id) or not self._from_target(msg):
            return None      # an answer to another ground station, or from another component
        self._ack_serial[msg.command] = self._ack_serial.get(msg.command, 0) + 1
        self._ack_result[msg.command] = msg.result
        return None

    def _on_param_value(self, msg, now):
        if not self._from_target(msg):
            return None
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii")
        self._params[name] = msg.param_value
        self._param_types[name] = msg.param_type
        self._param_serial[name] = self._param_serial.get(name, 0) + 1
        self._param_values += 1
        if msg.param_index != PARAM_INDEX_NONE and msg.param_index < msg.param_count:
            self._param_count = msg.param_count
            self._param_by_index[msg.param_index] = name
        return None

    def _on_timesync(self, msg, now):
        if msg.tc1 == 0:     # the vehicle asks us: answer with our clock
            if msg.get_srcSystem() != self.target_system:
                return None
            return mavlink.MAVLink_timesync_message(int(round(now * 1e9)), msg.ts1)
        rtt = self._timesync.on_reply(msg.tc1, msg.ts1, now)
        if rtt is not None:
            self._stats.on_rtt(rtt)
        return None

    def _on_attitude(self, msg, now):
        if self._from_target(msg):
            self._telemetry.add_message(msg)
        return None

    # -- ticker thread --------------------------------------------------------------
    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            due = None
            try:
                due = self.service()
                if self._tlog is not None:
                    self._tlog.poll()
            except Exception:
                self.errors += 1
                log.exception("periodic send failed")
            wait = due - self._clock() if due is not None else 0.2
            self._stop.wait(min(0.2, max(0.0, wait)))     # 0.2 s: the tlog flush tick
