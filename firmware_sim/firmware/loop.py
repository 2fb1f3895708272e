"""The 100 Hz firmware tick: the stages composed, and the ground station's entry points.

Everything the APM would do between reading its pins and writing its timers.
It sees only a :class:`firmware_sim.hal.SensorFrame` (raw counts) and returns
four ESC pulse widths.  Sub-rates come from the tick counter, never a clock,
so the same loop runs in lockstep and in real time.  One tick, in
Crazyflie's stage order (``records.py`` has the records):

    sensors.read_sensors   frame                  -> Readings   (SensorState)
    estimate.estimate      Readings               -> Estimate   (EstimatorState)
    modes / failsafes / arming: mode switch, link failsafes, stick gesture
    setpoint.setpoint      Readings, Estimate     -> Setpoint   (SetpointState)
    safety monitors        Estimate, Setpoint     -> disarm?    (MonitorState)
    control.control        Setpoint, Estimate     -> Control
    land.land_detector     Estimate               -> disarm?    (ModeState)
    control.outputs        Control                -> Outputs    (pwm_us)

Each stage is a function of the records and of its own immutable state; this
class holds the states, applies the decisions in that order, and keeps
:class:`FirmwareStatus`, the telemetry view the MAVLink endpoint reads.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from flightmath.vehicle import Vehicle
from firmware_sim import hal

from . import failsafes, modes
from .altitude import HeightEstimate
from .arming import ARM, DISARM, ArmingState, Health, preflight_failures, stick_gesture
from .config import MODE_GUIDED_NOGPS, MODE_LAND, MODE_STABILIZE, FirmwareParams, LoopRates
from .control import control, outputs
from .estimate import EstimatorState, estimate
from .land import land_detector, on_the_deck
from .mixer import Mixer
from .modes import ModeState
from .observer import Observer, ObserverState
from .records import TickRecords
from .safety import DISARM_FORCE_MAGIC, MonitorState, crash_check, estimator_health
from .sensors import MagCorrection, SensorState, health, read_sensors, rc_override
from .setpoint import SetpointState, guided_setpoint, setpoint, take_off_targets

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
    """The stage states and the tick.  ``last`` holds the last tick's records."""

    def __init__(self, params: FirmwareParams, vehicle: Vehicle):
        self.params = params
        self.vehicle = vehicle
        self.rates = LoopRates.of(params)
        self.dt = self.rates.dt
        self.observer = Observer(params.observer, params.mag_ref_ned_gauss)
        self.mixer = Mixer(vehicle)
        self._mag_correction = MagCorrection.of(params.mag_calibration)
        # Stage states (immutable: each replaced by its stage, never changed).
        self.sensors = SensorState.boot(params)
        self.estimator = EstimatorState.boot()
        self.modes = ModeState()
        self.arming = ArmingState()
        self.setpoints = SetpointState.boot()
        self.monitors = MonitorState()
        self.gcs_tick: int | None = None     # last ground-station heartbeat
        self.last: TickRecords | None = None
        self.status = FirmwareStatus()
        self.tick_count = 0

    # ------------------------------------------------------ state, read-only
    @property
    def state(self) -> ObserverState:
        return self.estimator.attitude

    @property
    def height(self) -> HeightEstimate:
        return self.estimator.height

    @property
    def alt_hold(self):
        return self.setpoints.alt_hold

    @property
    def armed(self) -> bool:
        return self.arming.armed

    @property
    def mode(self) -> int:
        return self.modes.mode

    @property
    def gyro_offset_rad_s(self) -> np.ndarray:
        return self.sensors.imu.offset_rad_s

    @property
    def landed(self) -> bool:
        """On the ground as far as the firmware can tell: disarmed, or the height
        estimate at the gear's touchdown height and not moving vertically."""
        return not self.armed or on_the_deck(self.height, self.params.land)

    # ------------------------------------------------------------ arming
    def arming_failures(self) -> list[str]:
        return preflight_failures(self.sensors.imu.calibrated, self.sensors.rc.sticks.throttle,
                                  self.state.q, health(self.sensors, self.tick_count, self.params),
                                  self.params.arming, throttle_required=self.mode != MODE_GUIDED_NOGPS)

    def arm(self) -> list[str]:
        """Arm if the checks pass; returns the reasons it refused (empty: armed)."""
        reasons = self.arming_failures()
        if reasons:
            self.say("Arm: " + reasons[0])
            return reasons
        self.arming = self.arming._replace(armed=True)
        self.setpoints = take_off_targets(self.setpoints, self.state.q, self.height.height_m)
        self.say("Arming motors")
        return []

    def disarm(self, why: str = "disarmed") -> None:
        if self.armed:
            self.arming = self.arming._replace(armed=False)
            self.say(why)

    def disarm_request(self, force: bool = False) -> str | None:
        """A ground station's disarm; the reason it was refused, or None (done).
        ArduCopter refuses it in flight (a free fall) unless forced."""
        if self.armed and not force and not self.landed:
            why = f"Disarm refused: flying ({self.height.height_m:.2f} m); force with {DISARM_FORCE_MAGIC}"
            self.say(why)
            return why
        self.disarm("Disarming motors")
        return None

    def set_mode(self, mode: int) -> bool:
        last_thrust = self.last.outputs.thrust_n if self.last is not None else 0.0
        done = modes.set_mode(mode, self.modes, self.setpoints, self.state.q, self.height.height_m,
                              last_thrust, self.tick_count)
        if done is None:
            return False
        self.modes, self.setpoints, text = done
        # A mode request also forgets the channels reported in RC_CHANNELS until
        # the next receiver frame (or override) is read: the old firmware did.
        self.sensors = self.sensors._replace(rc=self.sensors.rc._replace(effective_us=()))
        if text:
            self.say(text)
        return True

    # ------------------------------------------------------ ground station
    def set_attitude_target(self, q, thrust_normalised: float) -> None:
        """GUIDED_NOGPS setpoint: attitude and collective thrust as a fraction
        of ``4 b w_max^2``.  The endpoint has validated both."""
        self.setpoints = guided_setpoint(self.setpoints, q, thrust_normalised,
                                         self.vehicle.max_collective_thrust_n, self.tick_count)

    def rc_channels_us(self) -> tuple[int, ...]:
        """The channels the firmware is using: receiver, or override where set."""
        return self.sensors.rc.effective_us

    def gcs_heartbeat(self) -> None:
        self.gcs_tick = self.tick_count

    def rc_override(self, channels_us) -> None:
        """RC_CHANNELS_OVERRIDE (``sensors.rc_override``)."""
        self.sensors = self.sensors._replace(rc=rc_override(self.sensors.rc, channels_us, self.tick_count))

    def update_params(self, params: FirmwareParams) -> None:
        """New gains take effect at the next tick; estimator state is kept."""
        if (params.loop_rate_hz, params.mag_rate_hz, params.sonar_rate_hz) != (
                self.params.loop_rate_hz, self.params.mag_rate_hz, self.params.sonar_rate_hz):
            raise ValueError("loop, magnetometer and sonar rates change only at boot")
        old, self.params = self.params, params
        if (params.observer, params.mag_ref_ned_gauss) != (old.observer, old.mag_ref_ned_gauss):
            self.observer = Observer(params.observer, params.mag_ref_ned_gauss)
        if params.mag_calibration != old.mag_calibration:
            self._mag_correction = MagCorrection.of(params.mag_calibration)

    def say(self, text: str) -> None:
        """A status text for the ground station (STATUSTEXT) and the log."""
        self.status.messages.append(text)
        self.status.messages_total += 1
        self.status.last_message = text

    # ------------------------------------------------------------------ tick
    def tick(self, frame: hal.SensorFrame) -> tuple[int, int, int, int]:
        k, p, rates = self.tick_count, self.params, self.rates
        dt = rates.dt
        readings, self.sensors = read_sensors(frame, k, self.sensors, p, rates, self._mag_correction)
        est, self.estimator = estimate(readings, self.estimator, self.observer, p.altitude, dt)
        # Modes, failsafes, arming: each may change the mode or the armed state.
        switched, self.modes = modes.rc_mode(readings.mode_switch_us, self.modes, p.flight_modes)
        if switched is not None:
            self.set_mode(switched)
        for fs in failsafes.check(self.arming.armed, self.modes.mode, k, self.setpoints.guided_tick, self.gcs_tick,
                                  dt, p.failsafe):
            self.set_mode(fs.mode)
            if fs.hands_off:
                self.modes = self.modes._replace(hands_off=True)
            self.say(fs.text)
        sticks = readings.sticks
        gesture, self.arming = stick_gesture(sticks.throttle, sticks.yaw, self.arming, dt, p.arming)
        if gesture == ARM:
            self.arm()
        elif gesture == DISARM:
            self.disarm("disarmed by sticks")
        sp, self.setpoints = setpoint(est, sticks, self.modes.mode, self.modes.hands_off, self.arming.armed,
                                      self.setpoints, p, self.vehicle, dt)
        # Safety monitors on the estimate and the setpoint.
        self.monitors, text = estimator_health(est, readings.mag_gauss, readings.mag_new, self.monitors,
                                               p.safety, p.mag_ref_ned_gauss, rates.mag_every * dt)
        if text:
            self.say(text)
        self.monitors, crashed = crash_check(sp.q_desired, est, self.arming.armed, self.monitors, p.safety, dt)
        if crashed:
            self.status.crashed = True
            self.disarm("Crash: disarming")
        ctrl = control(sp, est, readings, p.attitude)
        if self.arming.armed and self.modes.mode == MODE_LAND:
            held, down = land_detector(self.modes.touchdown_s, est.height, p.land, dt)
            m = self.modes
            self.modes = ModeState(m.mode, m.switch_band, m.hands_off, held)
            if down:
                self.disarm("Landed: disarming")
        out = outputs(ctrl, self.arming.armed, self.mixer, self.vehicle)
        self.last = TickRecords(readings, est, sp, ctrl, out)
        self._update_status(self.last)
        self.tick_count += 1
        return out.pwm_us

    def _update_status(self, r: TickRecords) -> None:
        st, est, out = self.status, r.estimate, r.outputs
        st.tick, st.armed, st.mode = self.tick_count, self.armed, self.mode
        st.q, st.bias_rad_s = est.q, est.bias_rad_s
        st.gyro_rad_s, st.accel_m_s2, st.mag_gauss = (r.readings.gyro_rad_s, r.readings.accel_m_s2,
                                                      r.readings.mag_gauss)
        st.height_m, st.climb_rate_m_s = est.height.height_m, est.height.climb_rate_m_s
        if r.readings.sonar_m is not None:
            st.sonar_m = r.readings.sonar_m
        st.q_desired, st.thrust_n, st.torque_n_m = r.setpoint.q_desired, out.thrust_n, r.control.torque_n_m
        st.pwm_us, st.mixer_saturated, st.health = out.pwm_us, out.saturated, r.readings.health
        st.mag_reads, st.sonar_reads = self.sensors.mag.reads, self.sensors.sonar.reads
        st.estimate_ok, st.compass_innovation_rad = self.monitors.estimate_ok, self.monitors.innovation_rad
        st.landed = self.landed
