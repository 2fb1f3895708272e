"""The 100 Hz firmware tick: sensors -> observer -> setpoint -> attitude law -> mixer -> PWM.

Everything the APM would do between reading its pins and writing its timers.
It sees only a :class:`firmware_sim.hal.SensorFrame` (raw counts) and returns
four ESC pulse widths.  Sub-rates come from the tick counter, never a clock:
the magnetometer is read every ``loop/mag`` ticks, the sonar every
``loop/sonar`` ticks, so the same loop runs in lockstep and in real time.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from flightmath.magnetometer_model import soft_iron_matrix
from flightmath.quaternion import from_euler, to_euler, to_matrix
from flightmath.vehicle import GRAVITY_M_S2, Vehicle
from firmware_sim import hal

from .altitude import (AltitudeHoldState, HeightEstimate, altitude_thrust, correct_height,
                       predict_height, vertical_accel_up)
from .arming import Health, arming_failures
from .attitude import attitude_torque
from .config import (MODE_ALT_HOLD, MODE_GUIDED_NOGPS, MODE_LAND, MODE_NAMES, MODE_STABILIZE,
                     FirmwareParams)
from .mixer import Mixer
from .observer import Observer, ObserverState
from .safety import attitude_error_rad, compass_innovation_rad, limit_tilt
from .sticks import Sticks, stabilize_setpoint, sticks_from_rc, throttle_thrust

# ArduCopter's six flight-mode PWM bands on channel 5.
_MODE_BANDS_US = (1230, 1360, 1490, 1620, 1749)

MAX_GYRO_BIAS_RAD_S = 0.5   # MEMS gyro offsets are ~0.01-0.1 rad/s; beyond this the estimate is off
MESSAGES_KEPT = 256      # status texts the firmware keeps for its STATUSTEXT sender


@dataclass
class FirmwareStatus:
    """What the firmware knows after a tick (for telemetry and logs)."""
    tick: int = 0
    armed: bool = False
    mode: int = MODE_STABILIZE
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mag_gauss: np.ndarray = field(default_factory=lambda: np.zeros(3))
    height_m: float = 0.0
    climb_rate_m_s: float = 0.0
    sonar_m: float = float("nan")
    q_desired: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    thrust_n: float = 0.0
    torque_n_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pwm_us: tuple[int, int, int, int] = (0, 0, 0, 0)
    mixer_saturated: bool = False
    health: Health = Health(False, False, False, False)
    mag_reads: int = 0            # sub-rate task runs that found a new sample
    sonar_reads: int = 0
    last_message: str = ""
    landed: bool = True
    estimate_ok: bool = True          # the compass agrees with the attitude estimate
    compass_innovation_rad: float = 0.0   # low-passed angle(m_b, R^T m_ref)
    crashed: bool = False             # the crash check disarmed the vehicle
    # The last MESSAGES_KEPT texts (a long flight must not grow without bound);
    # messages_total counts every one, so a reader can tell what it missed.
    messages: deque = field(default_factory=lambda: deque(maxlen=MESSAGES_KEPT))
    messages_total: int = 0


class Firmware:
    def __init__(self, params: FirmwareParams, vehicle: Vehicle):
        self.params = params
        self.vehicle = vehicle
        self.dt = 1.0 / params.loop_rate_hz
        self.mag_every = params.loop_rate_hz // params.mag_rate_hz
        self.sonar_every = params.loop_rate_hz // params.sonar_rate_hz
        self.observer = Observer(params.observer, params.mag_ref_ned_gauss)
        self.mixer = Mixer(vehicle)
        cal = params.mag_calibration
        self._mag_K = soft_iron_matrix(cal.scale, cal.misalignment_rad)
        self._mag_b = np.asarray(cal.offset_gauss)
        self._mag_K_inv = np.linalg.inv(self._mag_K)  # (3.2): m = K^-1 (m~ - b)
        self.state = ObserverState()
        self.height = HeightEstimate()
        self.alt_hold = AltitudeHoldState()
        self.status = FirmwareStatus()
        self.tick_count = 0
        self.armed = False
        self.mode = MODE_STABILIZE
        self._rc_band: int | None = None   # last seen mode-switch position
        self._rc_channels: tuple[int, ...] = ()
        self._override: list[int] = [0] * hal.RC_CHANNELS  # 0: channel not overridden
        self._override_tick = -10**9
        # Ground-station links: GUIDED_NOGPS setpoint and heartbeat failsafes.
        self._guided_q = np.array([1.0, 0.0, 0.0, 0.0])
        self._guided_thrust_n = 0.0
        self._guided_tick = -10**9
        self._gcs_tick: int | None = None
        self._failsafe_hold = False
        self._channels_effective: tuple[int, ...] = ()
        self._yaw_target = 0.0
        self._height_target = 0.0
        self._stick_timer_s = 0.0
        self._touchdown_timer_s = 0.0
        self._last = {"imu": -10**9, "mag": -10**9, "sonar": -10**9, "rc": -10**9}
        self._mag = np.zeros(3)
        self._mag_reg: hal.MagSample | None = None
        self._sonar_reg: hal.SonarSample | None = None
        self._sonar_dt = 0.0
        self._mag_overflow = False
        self._imu_saturated = False
        self._gyro = np.zeros(3)
        self._accel = np.array([0.0, 0.0, -GRAVITY_M_S2])
        self._sticks = Sticks()
        self._rc_mode_us: int | None = None
        # Boot-time gyro calibration, as ArduCopter does: average the gyro while
        # the vehicle sits still, then subtract it.  Arming waits for it.
        self._gyro_cal_ticks = int(round(params.gyro_cal_s * params.loop_rate_hz))
        self._gyro_cal_sum = np.zeros(3)
        self._gyro_cal_n = 0
        self.gyro_offset_rad_s = np.zeros(3)
        self._crash_timer_s = 0.0
        self._innov_rad = 0.0
        self._r33 = 1.0
        self._sonar_new: float | None = None

    # ----------------------------------------------------------------- stages
    def _read_sensors(self, frame: hal.SensorFrame) -> None:
        k = self.tick_count
        if frame.imu:
            # The 100 Hz loop averages the 200 Hz samples it finds (as ArduCopter does).
            gx = gy = gz = ax = ay = az = 0
            saturated = False
            for s in frame.imu:
                g, a = s.gyro_lsb, s.accel_lsb
                gx, gy, gz, ax, ay, az = gx + g[0], gy + g[1], gz + g[2], ax + a[0], ay + a[1], az + a[2]
                # A reading pinned at an int16 limit is a saturated axis.
                saturated = (saturated or hal.INT16_MAX in g or hal.INT16_MIN in g
                             or hal.INT16_MAX in a or hal.INT16_MIN in a)
            self._imu_saturated = saturated
            n = len(frame.imu)
            g = (gx / n, gy / n, gz / n)
            a = (ax / n, ay / n, az / n)
            gyro = hal.gyro_to_rad_s(g)
            if self._gyro_cal_n < self._gyro_cal_ticks:
                self._gyro_cal_sum += gyro
                self._gyro_cal_n += 1
                self.gyro_offset_rad_s = self._gyro_cal_sum / self._gyro_cal_n
            self._gyro = gyro - self.gyro_offset_rad_s
            self._accel = hal.accel_to_m_s2(a)
            self._last["imu"] = k
        # Mag and sonar samples land in their "registers" whenever the chip
        # has one; the sub-rate task reads the register on its own ticks.
        if frame.mag is not None:
            self._mag_reg = frame.mag
        if frame.sonar is not None:
            self._sonar_reg = frame.sonar
        if frame.rc is not None:
            self._rc_channels = frame.rc.channels_us
            self._last["rc"] = k
        fs = self.params.failsafe
        override_live = (k - self._override_tick) * self.dt <= fs.rc_override_timeout_s
        if frame.rc is not None or override_live or self._override_tick == k - 1:  # or just expired
            ch = list(self._rc_channels) or [0] * hal.RC_CHANNELS
            if override_live:
                ch = [o if o else c for o, c in zip(self._override, ch + [0] * (8 - len(ch)))]
            self._channels_effective = tuple(ch)
            if ch[2]:
                self._sticks = sticks_from_rc(ch[:4], self.params.rc)
            self._rc_mode_us = ch[4] if len(ch) > 4 and ch[4] else None
        if not override_live and (k - self._last["rc"]) * self.dt > 0.5:
            self._sticks = Sticks()  # no transmitter and no override: hands off
        if k % self.mag_every == 0 and self._mag_reg is not None:
            mag, self._mag_reg = self._mag_reg, None
            self._mag_overflow = hal.MAG_OVERFLOW in mag.mag_lsb
            if not self._mag_overflow:
                self._mag = self._mag_K_inv @ (hal.mag_to_gauss(mag.mag_lsb) - self._mag_b)  # (3.2)
                self._last["mag"] = k
                self.status.mag_reads += 1
        self._sonar_new = None
        if k % self.sonar_every == 0 and self._sonar_reg is not None:
            sonar, self._sonar_reg = self._sonar_reg, None
            self._sonar_new = sonar.range_in * hal.INCH_M
            self._sonar_dt = (k - self._last["sonar"]) * self.dt
            self._last["sonar"] = k
            self.status.sonar_reads += 1

    def _health(self) -> Health:
        k, hz = self.tick_count, self.params.loop_rate_hz
        fresh = lambda name, s: (k - self._last[name]) <= s * hz  # noqa: E731
        return Health(imu_ok=fresh("imu", 0.05) and not self._imu_saturated,
                      mag_ok=fresh("mag", 0.1) and not self._mag_overflow,
                      sonar_ok=fresh("sonar", self.params.altitude.sonar_timeout_s),
                      rc_ok=fresh("rc", 0.5))

    def _estimate(self) -> None:
        self.state = self.observer.step(self.state, self._gyro, self._accel, self._mag, self.dt)
        rot = to_matrix(self.state.q)
        self.height = predict_height(self.height, vertical_accel_up(rot, self._accel), self.dt)
        if self._sonar_new is not None:
            # The beam is along body z; its range times R33 is the vertical height.
            h = self._sonar_new * max(rot[2, 2], 0.5)
            self.height = correct_height(self.height, h, min(self._sonar_dt, 0.2),
                                         self.params.altitude)
        self._r33 = rot[2, 2]

    def _rc_mode(self) -> int | None:
        """The mode-switch position's mode, only when the switch has moved
        (as in ArduCopter: a ground-station mode change holds until then)."""
        if self._rc_mode_us is None:
            return None
        band = sum(self._rc_mode_us > edge for edge in _MODE_BANDS_US)
        if band == self._rc_band:
            return None
        self._rc_band = band
        return self.params.flight_modes[band]

    def _arm_logic(self, health: Health) -> None:
        s, p = self._sticks, self.params.arming
        low = s.throttle <= p.max_throttle
        if low and abs(s.yaw) > 0.9:
            self._stick_timer_s += self.dt
        else:
            self._stick_timer_s = 0.0
        if self._stick_timer_s >= p.stick_hold_s:
            self._stick_timer_s = -1e9  # one action per hold
            if s.yaw > 0 and not self.armed:
                self.arm()
            elif s.yaw < 0 and self.armed:
                self.disarm("disarmed by sticks")

    def arming_failures(self) -> list[str]:
        roll, pitch, _ = to_euler(self.state.q)
        if self._gyro_cal_n < self._gyro_cal_ticks:
            return ["gyro calibration in progress: keep the vehicle still"]
        return arming_failures(self._sticks.throttle, roll, pitch, self._health(), self.params.arming,
                               throttle_required=self.mode != MODE_GUIDED_NOGPS)

    def arm(self) -> list[str]:
        """Arm if the checks pass; returns the reasons it refused (empty: armed)."""
        reasons = self.arming_failures()
        if reasons:
            self._say("Arm: " + reasons[0])
            return reasons
        self.armed = True
        self.alt_hold = AltitudeHoldState()
        self._height_target = self.height.height_m
        self._yaw_target = float(to_euler(self.state.q)[2])
        self._say("Arming motors")
        return []

    def disarm(self, why: str = "disarmed") -> None:
        if self.armed:
            self.armed = False
            self._say(why)

    @property
    def landed(self) -> bool:
        """On the ground as far as the firmware can tell: disarmed, or the height
        estimate at the gear's touchdown height and not moving vertically."""
        if not self.armed:
            return True
        lp = self.params.land
        return self.height.height_m < lp.touchdown_height_m and abs(self.height.climb_rate_m_s) < 0.15

    def disarm_request(self, force: bool = False) -> str | None:
        """A ground station's disarm; the reason it was refused, or None (done).
        ArduCopter refuses it in flight (a free fall) unless forced."""
        if self.armed and not force and not self.landed:
            why = f"Disarm refused: flying ({self.height.height_m:.2f} m); force with 21196"
            self._say(why)
            return why
        self.disarm("Disarming motors")
        return None

    def set_mode(self, mode: int) -> bool:
        if mode not in MODE_NAMES:
            return False
        self._failsafe_hold = False
        self._channels_effective: tuple[int, ...] = ()
        if mode != self.mode:
            if mode in (MODE_ALT_HOLD, MODE_LAND):
                self._height_target = self.height.height_m
                self.alt_hold = AltitudeHoldState()
            if mode == MODE_GUIDED_NOGPS:
                # Until the first setpoint: level at the present heading and the
                # present thrust; the setpoint timeout starts now.
                self._guided_q = from_euler(0.0, 0.0, float(to_euler(self.state.q)[2]))
                self._guided_thrust_n = self.status.thrust_n
                self._guided_tick = self.tick_count
            self._touchdown_timer_s = 0.0
            self.mode = mode
            self._say(f"Mode {MODE_NAMES[mode]}")
        return True

    # ------------------------------------------------------ ground station
    def set_attitude_target(self, q, thrust_normalised: float) -> None:
        """GUIDED_NOGPS setpoint: attitude and collective thrust as a fraction
        of ``4 b w_max^2``.  The endpoint has validated both."""
        self._guided_q = np.asarray(q, dtype=float) / np.linalg.norm(q)
        self._guided_thrust_n = float(thrust_normalised) * self.vehicle.max_collective_thrust_n
        self._guided_tick = self.tick_count

    def rc_channels_us(self) -> tuple[int, ...]:
        """The channels the firmware is using: receiver, or override where set."""
        return self._channels_effective

    def gcs_heartbeat(self) -> None:
        self._gcs_tick = self.tick_count

    def rc_override(self, channels_us) -> None:
        """RC_CHANNELS_OVERRIDE: 0 releases a channel to the receiver,
        65535 leaves it as it was (MAVLink's convention)."""
        for i, v in enumerate(list(channels_us)[:hal.RC_CHANNELS]):
            if v != 65535:
                self._override[i] = int(v)
        self._override_tick = self.tick_count

    def update_params(self, params: FirmwareParams) -> None:
        """New gains take effect at the next tick; estimator state is kept."""
        if (params.loop_rate_hz, params.mag_rate_hz, params.sonar_rate_hz) != (
                self.params.loop_rate_hz, self.params.mag_rate_hz, self.params.sonar_rate_hz):
            raise ValueError("loop, magnetometer and sonar rates change only at boot")
        old, self.params = self.params, params
        if (params.observer, params.mag_ref_ned_gauss) != (old.observer, old.mag_ref_ned_gauss):
            self.observer = Observer(params.observer, params.mag_ref_ned_gauss)
        if params.mag_calibration != old.mag_calibration:
            cal = params.mag_calibration
            self._mag_K = soft_iron_matrix(cal.scale, cal.misalignment_rad)
            self._mag_K_inv = np.linalg.inv(self._mag_K)
            self._mag_b = np.asarray(cal.offset_gauss)

    def _failsafes(self) -> None:
        """Stale setpoint -> level, ALT_HOLD; GCS silent -> LAND.  Neither
        returns to the earlier mode by itself."""
        fs, k = self.params.failsafe, self.tick_count
        if (self.armed and self.mode == MODE_GUIDED_NOGPS
                and (k - self._guided_tick) * self.dt > fs.setpoint_timeout_s):
            self.set_mode(MODE_ALT_HOLD)
            self._failsafe_hold = True
            self._say("Failsafe: setpoint timeout, level and ALT_HOLD")
        if (self.armed and self._gcs_tick is not None and self.mode != MODE_LAND
                and (k - self._gcs_tick) * self.dt > fs.gcs_timeout_s):
            self.set_mode(MODE_LAND)
            self._say("Failsafe: ground station lost, LAND")

    def _say(self, text: str) -> None:
        self.status.messages.append(text)
        self.status.messages_total += 1
        self.status.last_message = text

    def _setpoint(self) -> tuple[np.ndarray, float]:
        """Desired attitude and collective thrust for the active mode."""
        s, p, dt = self._sticks, self.params, self.dt
        if self._failsafe_hold:
            s = Sticks(throttle=0.5)  # hands off: level, hold the sonar height
        if self.mode == MODE_GUIDED_NOGPS:
            self._yaw_target = float(to_euler(self.state.q)[2])
            sp = p.safety
            t_max = self.vehicle.max_collective_thrust_n
            thrust = min(max(self._guided_thrust_n, sp.guided_thrust_min * t_max),
                         sp.guided_thrust_max * t_max)
            return limit_tilt(self._guided_q, math.radians(sp.guided_tilt_max_deg)), thrust
        if not self.armed or s.throttle <= p.arming.max_throttle:
            # On the ground the yaw stick arms and disarms; it must not wind
            # up a heading the vehicle would snap to at take-off.
            self._yaw_target = float(to_euler(self.state.q)[2])
        q_d, self._yaw_target = stabilize_setpoint(s, self._yaw_target, dt, p.stabilize)
        if self.mode == MODE_STABILIZE:
            return q_d, throttle_thrust(s.throttle, self.vehicle.max_collective_thrust_n)
        alt = p.altitude
        if self.mode == MODE_ALT_HOLD:
            stick = s.throttle - 0.5
            band = alt.stick_deadband
            climb = 0.0 if abs(stick) <= band else \
                math.copysign((abs(stick) - band) / (0.5 - band), stick) * alt.max_climb_rate_m_s
        else:  # LAND: level-ish (pilot may still nudge) and a fixed descent profile
            lp = p.land
            rate = lp.descent_rate_m_s if self.height.height_m > lp.final_height_m \
                else lp.final_descent_rate_m_s
            climb = -rate
        # Move the target with the commanded climb, but never let it run away
        # from the vehicle (on the ground it would wind the loop up).
        h = self.height.height_m
        self._height_target = min(max(self._height_target + climb * dt, h - 0.5), h + 0.5)
        thrust, self.alt_hold = altitude_thrust(self.alt_hold, self.height, self._height_target,
                                                climb, self._r33, self.vehicle.mass_kg, dt, alt)
        return q_d, thrust

    def _land_detector(self) -> None:
        if not (self.armed and self.mode == MODE_LAND):
            return
        lp = self.params.land
        down = (self.height.height_m < lp.touchdown_height_m and abs(self.height.climb_rate_m_s) < 0.15)
        self._touchdown_timer_s = self._touchdown_timer_s + self.dt if down else 0.0
        if self._touchdown_timer_s >= lp.touchdown_hold_s:
            self.disarm("Landed: disarming")

    def _estimator_health(self) -> None:
        """Low-passed compass innovation against the estimate (see safety.py);
        the change of verdict is said once each way."""
        sp = self.params.safety
        if self._last["mag"] == self.tick_count:   # a fresh compass sample this tick
            innov = compass_innovation_rad(to_matrix(self.state.q), self._mag,
                                           self.params.mag_ref_ned_gauss)
            a = min(1.0, self.mag_every * self.dt / sp.est_filter_s)
            self._innov_rad += a * (innov - self._innov_rad)
        st = self.status
        limit = math.radians(sp.est_innov_max_deg)
        # Hysteresis (back to OK below 70 % of the limit): an innovation hovering
        # at the limit must not fill the link with alternating texts.
        ok = self._innov_rad <= (limit if st.estimate_ok else 0.7 * limit)
        # A bias estimate beyond any real gyro's offset is a filter gone wrong.
        ok = ok and bool(np.all(np.abs(self.state.bias_rad_s) < MAX_GYRO_BIAS_RAD_S))
        if ok != st.estimate_ok:
            self._say("Estimator OK again" if ok else
                      f"Estimator off: compass disagrees by {math.degrees(self._innov_rad):.0f} deg")
        st.estimate_ok, st.compass_innovation_rad = ok, self._innov_rad

    def _crash_check(self, q_d) -> None:
        """Out of control (attitude error large) and not climbing for crash_time_s: disarm."""
        sp = self.params.safety
        crashing = (sp.crash_check and self.armed
                    and attitude_error_rad(q_d, self.state.q) > math.radians(sp.crash_angle_err_deg)
                    and self.height.climb_rate_m_s < sp.crash_climb_min_m_s)
        self._crash_timer_s = self._crash_timer_s + self.dt if crashing else 0.0
        if self._crash_timer_s >= sp.crash_time_s:
            self._crash_timer_s = 0.0
            self.status.crashed = True
            self.disarm("Crash: disarming")

    # ------------------------------------------------------------------ tick
    def tick(self, frame: hal.SensorFrame) -> tuple[int, int, int, int]:
        self._read_sensors(frame)
        health = self._health()
        self._estimate()
        rc_mode = self._rc_mode()
        if rc_mode is not None:
            self.set_mode(rc_mode)
        self._failsafes()
        self._arm_logic(health)
        q_d, thrust = self._setpoint()
        # ANGLE_MAX on every source: sticks, setpoints, failsafes.
        q_d = limit_tilt(q_d, math.radians(self.params.safety.angle_max_deg))
        self._estimator_health()
        self._crash_check(q_d)
        torque = attitude_torque(q_d, self.state.q, self._gyro, self.state.bias_rad_s,
                                 self.params.attitude)  # (4.10)
        self._land_detector()
        if self.armed:
            mix = self.mixer.mix(torque, thrust)
            pwm = self.mixer.pwm_us(mix.omega_sq)
            saturated, thrust_out = mix.saturated, mix.thrust_n
        else:
            pwm = (self.vehicle.rotors.pwm_min_us,) * 4
            saturated, thrust_out = False, 0.0
        st = self.status
        st.tick, st.armed, st.mode = self.tick_count, self.armed, self.mode
        st.q, st.bias_rad_s = self.state.q, self.state.bias_rad_s
        st.gyro_rad_s, st.accel_m_s2, st.mag_gauss = self._gyro, self._accel, self._mag
        st.height_m, st.climb_rate_m_s = self.height.height_m, self.height.climb_rate_m_s
        if self._sonar_new is not None:
            st.sonar_m = self._sonar_new
        st.q_desired, st.thrust_n, st.torque_n_m = q_d, thrust_out, torque
        st.pwm_us, st.mixer_saturated, st.health = pwm, saturated, health
        st.landed = self.landed
        self.tick_count += 1
        return pwm

