"""The tick's stages on their own: immutable records, states replaced never changed,
and the mode, failsafe and arming rules as functions."""
import dataclasses

import numpy as np
import pytest

from firmware_sim import configs, hal
from firmware_sim.firmware import failsafes, modes
from firmware_sim.firmware.altitude import AltitudeHoldState
from firmware_sim.firmware.arming import ARM, DISARM, ArmingParams, ArmingState, stick_gesture
from firmware_sim.firmware.config import (MODE_ALT_HOLD, MODE_GUIDED_NOGPS, MODE_LAND, MODE_STABILIZE,
                                          FailsafeParams, LoopRates)
from firmware_sim.firmware.estimate import estimate
from firmware_sim.firmware.loop import Firmware
from firmware_sim.firmware.observer import Observer
from firmware_sim.firmware.sensors import MagCorrection, SensorState, read_sensors
from firmware_sim.firmware.setpoint import SetpointState, setpoint
from firmware_sim.firmware.sticks import Sticks
from firmware_sim.sitl import PilotInput, Sitl, demo_script
from flightmath import quaternion as Q


@pytest.fixture(scope="module")
def flown():
    """A SITL run past gyro calibration, armed in ALT_HOLD."""
    sitl = Sitl(configs.load_vehicle(), configs.load_firmware(), configs.load_world(),
                configs.load_sensors(), seed=3)
    sitl.run(demo_script(hover_s=0.5)[:4])
    assert sitl.firmware.armed and sitl.firmware.mode == MODE_ALT_HOLD
    return sitl


def test_the_last_records_are_immutable_and_agree_with_the_status(flown):
    fw = flown.firmware
    last = fw.last
    for record in (last.readings, last.estimate, last.setpoint, last.control, last.outputs):
        with pytest.raises(AttributeError):
            setattr(record, record._fields[0], None)
    assert last.outputs.pwm_us == fw.status.pwm_us
    assert last.readings.tick == fw.tick_count - 1 == fw.status.tick
    np.testing.assert_array_equal(last.estimate.q, fw.state.q)
    np.testing.assert_array_equal(last.setpoint.q_desired, fw.status.q_desired)


def same(a, b) -> bool:
    """Field by field, arrays by value: records and states hold numpy arrays."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, tuple):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def test_the_sensor_and_estimate_stages_are_pure(flown):
    """Twice the same inputs, twice the same outputs; the state passed in is untouched."""
    fw = flown.firmware
    params, rates = fw.params, LoopRates.of(fw.params)
    cal = MagCorrection.of(params.mag_calibration)
    frame = flown.world.step(flown.pwm, PilotInput(throttle=0.5).sticks())
    state = fw.sensors
    before = state._replace(imu=state.imu._replace(cal_sum=state.imu.cal_sum.copy()))
    a, sa = read_sensors(frame, fw.tick_count, state, params, rates, cal)
    b, sb = read_sensors(frame, fw.tick_count, state, params, rates, cal)
    assert same(a, b) and same(sa, sb) and same(state, before)
    est_state = fw.estimator
    q_before = est_state.attitude.q.copy()
    observer = Observer(params.observer, params.mag_ref_ned_gauss)
    ea, na = estimate(a, est_state, observer, params.altitude, rates.dt)
    eb, nb = estimate(a, est_state, observer, params.altitude, rates.dt)
    assert same(ea, eb) and same(na, nb)
    np.testing.assert_array_equal(est_state.attitude.q, q_before)


def test_alt_hold_moves_its_own_target_and_leaves_the_old_state_alone(flown):
    fw = flown.firmware
    est = fw.last.estimate
    old = SetpointState.boot()._replace(height_target_m=est.height.height_m)
    climb = Sticks(throttle=1.0)
    sp, new = setpoint(est, climb, MODE_ALT_HOLD, False, True, old, fw.params, fw.vehicle, fw.dt)
    assert old.height_target_m == est.height.height_m and old.alt_hold == AltitudeHoldState()
    assert new.height_target_m > old.height_target_m and sp.thrust_n > 0


def test_entering_alt_hold_or_guided_resets_what_set_mode_says():
    sp = SetpointState.boot()._replace(height_target_m=3.0, alt_hold=AltitudeHoldState(1.5))
    st = modes.ModeState(MODE_STABILIZE, hands_off=True)
    q = Q.from_euler(0.1, 0.0, 1.0)
    st2, sp2, text = modes.set_mode(MODE_ALT_HOLD, st, sp, q, 0.8, 11.0, 42)
    assert (st2.mode, st2.hands_off, sp2.height_target_m, sp2.alt_hold, text) == (
        MODE_ALT_HOLD, False, 0.8, AltitudeHoldState(), "Mode ALT_HOLD")
    _, sp3, _ = modes.set_mode(MODE_GUIDED_NOGPS, st2, sp2, q, 0.8, 11.0, 42)
    assert sp3.guided_thrust_n == 11.0 and sp3.guided_tick == 42
    np.testing.assert_allclose(Q.to_euler(sp3.guided_q), [0.0, 0.0, 1.0], atol=1e-12)
    assert modes.set_mode(99, st, sp, q, 0.8, 11.0, 42) is None
    same, _, said = modes.set_mode(MODE_STABILIZE, st, sp, q, 0.8, 11.0, 42)
    assert said is None and not same.hands_off


def test_the_mode_switch_counts_only_when_it_moves():
    flight_modes = (0, 0, 2, 2, 9, 9)
    mode, st = modes.rc_mode(1800, modes.ModeState(), flight_modes)
    assert mode == MODE_LAND
    again, st2 = modes.rc_mode(1800, st, flight_modes)
    assert again is None and st2 is st


def test_both_link_failsafes_fire_in_order_in_one_tick():
    fs = FailsafeParams()
    fired = failsafes.check(True, MODE_GUIDED_NOGPS, 1000, 0, 0, 0.01, fs)
    assert [f.mode for f in fired] == [MODE_ALT_HOLD, MODE_LAND]
    assert [f.hands_off for f in fired] == [True, False]
    assert failsafes.check(False, MODE_GUIDED_NOGPS, 1000, 0, 0, 0.01, fs) == ()


def test_rc_loss_is_arducopters_half_second():
    assert failsafes.RC_LOSS_TIMEOUT_S == 0.5
    assert not failsafes.rc_lost(50, 0, 0.01) and failsafes.rc_lost(51, 0, 0.01)


def test_the_rc_stage_goes_hands_off_after_rc_loss():
    params = configs.load_firmware()
    rates = LoopRates.of(params)
    cal = MagCorrection.of(params.mag_calibration)
    st = SensorState.boot(params)
    full = hal.RcFrame(0, (1500, 1500, 1900, 1500, 1000, 1500, 1500, 1500))
    r, st = read_sensors(hal.SensorFrame(0, rc=full), 0, st, params, rates, cal)
    assert r.sticks.throttle == 1.0
    for k in range(1, 52):
        r, st = read_sensors(hal.SensorFrame(k * 10_000), k, st, params, rates, cal)
        assert (r.sticks == Sticks()) == (k * rates.dt > failsafes.RC_LOSS_TIMEOUT_S)


def test_the_stick_gesture_arms_after_the_hold_once():
    p = ArmingParams()
    st, dt, actions = ArmingState(), 0.01, []
    for _ in range(int(p.stick_hold_s / dt) + 50):
        action, st = stick_gesture(0.0, 1.0, st, dt, p)
        actions.append(action)
    assert actions.count(ARM) == 1 and DISARM not in actions


def test_firmware_surface_is_read_only_state():
    fw = Firmware(configs.load_firmware(), configs.load_vehicle())
    with pytest.raises(AttributeError):
        fw.armed = True
    assert fw.mode == MODE_STABILIZE and not fw.armed and fw.last is None
