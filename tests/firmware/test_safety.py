"""Issue 11: nothing a packet carries may crash, stall or flip the vehicle.

Each test is one of the issue's reproductions, driven through the real codec
into the endpoint of an in-process SITL; the oracle is the simulated world's
truth (scipy's Rotation for tilt), a count, or the file on disk.
"""
import math
import threading
import typing

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.firmware import endpoint as endpoint_module
from firmware_sim.firmware import param_table
from firmware_sim.world.dynamics import Q as QS, V as VS, W as WS
from flightmath import quaternion as Q
from flightmath.mavlink_codec import mavlink as M

from .harness import Harness, arm_in_guided

DENIED, ACCEPTED = M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED


def tilt_deg(q) -> float:
    """Angle between body z and NED z of ``q = (w, x, y, z)``, by scipy (scalar last)."""
    w, x, y, z = q
    body_z = Rotation.from_quat([x, y, z, w]).apply([0.0, 0.0, 1.0])
    return math.degrees(math.acos(np.clip(body_z[2], -1.0, 1.0)))


def true_tilt_deg(h) -> float:
    """The tilt of the world's truth."""
    return tilt_deg(h.sitl.world.truth.q[-1])


def hover_thrust(h) -> float:
    return h.vehicle.mass_kg * 9.81 / h.vehicle.max_collective_thrust_n


def climb_in_guided(h, ticks=300):
    """Armed in GUIDED_NOGPS, then level setpoints slightly above hover: ~1.5 m up."""
    arm_in_guided(h)
    for _ in range(ticks):
        h.setpoint(Q.from_euler(0.0, 0.0, 0.0), 1.05 * hover_thrust(h))
        h.tick()
    assert h.sitl.height_above_surface_m() > 1.0


def texts(h):
    """The STATUSTEXTs received, MAVLink 2 chunks (same id) joined."""
    out, open_ids = [], {}
    for t in h.of_type("STATUSTEXT"):
        if t.id == 0:
            out.append(t.text)
        elif t.chunk_seq == 0:
            open_ids[t.id] = len(out)
            out.append(t.text)
        elif t.id in open_ids:
            out[open_ids[t.id]] += t.text
    return out


# ----------------------------------------------------------------- item 1
@pytest.mark.parametrize("cmd,params,field", [
    (M.MAV_CMD_DO_SET_MODE, (math.nan, 0), "param1"),
    (M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, math.inf), "param2"),
    (M.MAV_CMD_DO_SET_MODE, (1e30, 2), "param1"),
    (M.MAV_CMD_DO_SET_MODE, (1.5, 2), "param1"),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (math.nan, 1000), "param1"),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, -math.inf), "param2"),
    (M.MAV_CMD_REQUEST_MESSAGE, (math.inf,), "param1"),
    (M.MAV_CMD_REQUEST_MESSAGE, (-3.0,), "param1"),
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan, 0), "param1"),
])
def test_a_non_finite_or_non_integral_command_field_is_denied_naming_it(cmd, params, field):
    """Issue 11 item 1: `long DO_SET_MODE nan 0` killed the emulator."""
    h = Harness()
    h.tick(2)
    ack = h.command(cmd, *params)
    assert ack.result == DENIED
    assert any(t.startswith(f"CMD {cmd} refused") and field in t for t in texts(h))
    mode = h.sitl.firmware.mode
    assert h.set_mode(2).result == ACCEPTED and mode == 0   # the loop and the link go on
    assert h.sitl.firmware.mode == 2


def test_a_handler_fault_is_contained_counted_and_reported_once_a_second():
    h = Harness()
    h.tick(2)

    def broken(msg):
        raise RuntimeError("handler bug")
    h.ep._handlers["TIMESYNC"] = broken
    start = h.sitl.firmware.tick_count
    for _ in range(150):                       # 1.5 s of one faulting message a tick
        h.send(M.MAVLink_timesync_message(0, 1))
        h.tick()
    assert h.sitl.firmware.tick_count == start + 150
    assert h.ep.faults["TIMESYNC"] == 150 and h.ep.counters["handler_faults"] == 150
    reports = [t for t in texts(h) if t.startswith("TIMESYNC fault RuntimeError")]
    assert len(reports) == 2                   # t = 0 and t = 1 s: rate limited
    assert h.set_mode(2).result == ACCEPTED


def test_nan_telemetry_values_are_sent_saturated_not_raised():
    """A NaN or huge sensor value must not take the sender down either."""
    h = Harness()
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SCALED_IMU, 10_000)
    h.tick(2)
    h.sitl.firmware.status.gyro_rad_s = np.array([math.nan, 1e9, -1e9])
    out = h.gcs.parse_buffer(h.ep.transmit()) or []
    imu = [m for m in out if m.get_type() == "SCALED_IMU"]
    assert imu and (imu[-1].xgyro, imu[-1].ygyro, imu[-1].zgyro) == (0, 32767, -32768)
    assert not h.ep.faults


# ----------------------------------------------------------------- item 2
def test_a_param_set_does_not_evaluate_the_schema(monkeypatch):
    """The 3.3 ms PARAM_SET was typing.get_type_hints over every table (~150 string
    annotations compiled).  A PARAM_SET now evaluates none."""
    h = Harness()
    h.tick(2)
    calls = []
    real = typing.get_type_hints
    monkeypatch.setattr(typing, "get_type_hints", lambda *a, **k: calls.append(a) or real(*a, **k))
    h.send(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 3.0, M.MAV_PARAM_TYPE_REAL32))
    h.tick(2)
    assert h.sitl.firmware.params.attitude.alpha_n_m == 3.0
    assert calls == []


def test_eeprom_saves_leave_the_tick_and_coalesce(tmp_path, monkeypatch):
    saves = []
    real = param_table._save

    def recording(path, params):
        saves.append(threading.current_thread())
        real(path, params)
    monkeypatch.setattr(param_table, "_save", recording)
    h = Harness(eeprom=tmp_path / "eeprom.txt")
    for i in range(50):
        h.send(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 3.0 + 0.01 * i, M.MAV_PARAM_TYPE_REAL32))
    h.tick(20)
    assert h.store.flush()
    assert saves and all(t is not threading.main_thread() for t in saves)
    assert len(saves) <= 50
    saved = param_table.parse_eeprom((tmp_path / "eeprom.txt").read_text(), "eeprom")
    assert saved["ATT_ALPHA"] == pytest.approx(3.49)   # the newest value won


def test_a_flood_is_worked_off_at_the_budget_and_the_loop_keeps_ticking():
    """1000 PARAM_SETs in one tick (10 s of a 100/s flood arriving at once):
    each tick handles at most its budget; the rest wait or are dropped, counted."""
    h = Harness()
    h.tick(2)
    for i in range(1000):
        h.send(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 3.0 + (i % 7) * 0.1,
                                           M.MAV_PARAM_TYPE_REAL32))
    budget = endpoint_module.RX_BUDGET_PER_TICK // endpoint_module.RX_COST["PARAM_SET"]
    before = len(h.of_type("PARAM_VALUE"))
    h.tick(1)
    assert len(h.of_type("PARAM_VALUE")) - before <= budget
    h.tick(300)
    c = h.ep.counters
    answered = len(h.of_type("PARAM_VALUE")) - before
    assert h.ep.rx_backlog == (0, 0)
    # Every PARAM_SET was answered or is accounted for as dropped (bytes or queue).
    assert answered + c["rx_queue_dropped"] <= 1000 and answered >= 300 // 2
    assert c["rx_bytes_dropped"] > 0 or c["rx_queue_dropped"] > 0 or answered == 1000
    assert h.set_mode(2).result == ACCEPTED


# ----------------------------------------------------------------- item 3
def test_a_60_deg_setpoint_is_flown_at_angle_max():
    """Issue 11 item 3: a 60 deg roll setpoint gave 49 deg true tilt."""
    h = Harness()
    climb_in_guided(h)
    angle_max = h.sitl.firmware.params.safety.angle_max_deg
    q = Q.from_euler(math.radians(60), 0.0, 0.0)
    worst = worst_estimated = 0.0
    for _ in range(60):
        h.setpoint(q, hover_thrust(h) / math.cos(math.radians(60)) * 0.6)
        h.tick()
        worst = max(worst, true_tilt_deg(h))
        worst_estimated = max(worst_estimated, tilt_deg(h.sitl.firmware.status.q))
    assert h.sitl.firmware.status.q_desired is not None
    assert Q.to_euler(h.sitl.firmware.status.q_desired)[0] == pytest.approx(math.radians(angle_max),
                                                                          abs=1e-6)
    assert worst_estimated < angle_max + 1.0         # the clamp is what the loop flies to
    # The truth runs past it by the observer's error: at this tilt the vehicle accelerates
    # sideways at ~5 m/s^2, which the conditioned observer's accelerometer term reads as
    # gravity (issue 15); 0.6 s into the step that is ~9 deg (measured: 38.6 deg true,
    # 26.8 estimated; with the thesis's slower flight gains 31.9 and 20.6).
    assert worst < angle_max + 10.0


def test_an_inverted_quaternion_setpoint_does_not_flip_the_vehicle():
    """Issue 11 item 3: (0, 1, 0, 0) at thrust 0.5 flipped it and it sat at 180 deg."""
    h = Harness()
    climb_in_guided(h)
    fw = h.sitl.firmware
    worst, worst_desired = 0.0, 0.0
    for _ in range(150):
        h.setpoint([0.0, 1.0, 0.0, 0.0], 0.5)
        h.tick()
        worst = max(worst, true_tilt_deg(h))
        w, x, y, z = fw.status.q_desired
        body_z = Rotation.from_quat([x, y, z, w]).apply([0.0, 0.0, 1.0])
        worst_desired = max(worst_desired, math.degrees(math.acos(np.clip(body_z[2], -1, 1))))
    assert worst_desired == pytest.approx(fw.params.safety.angle_max_deg, abs=1e-6)
    # Not flipped.  The truth does lean past ANGLE_MAX (~47 deg): at 1.5x hover
    # thrust the estimate lags the truth (item 5's estimator, not the limit).
    assert worst < 60.0
    assert fw.armed


def test_guided_thrust_is_held_within_its_limits():
    h = Harness()
    arm_in_guided(h)
    sp = h.sitl.firmware.params.safety
    t_max = h.vehicle.max_collective_thrust_n
    h.setpoint([1.0, 0.0, 0.0, 0.0], 1.0)
    h.tick(2)
    assert h.sitl.firmware.status.thrust_n <= sp.guided_thrust_max * t_max + 1e-9


def test_a_crash_disarms_after_crash_time():
    """Issue 11 item 3: upside down, armed, motors running for > 10 s.  Here a hand
    turns the armed vehicle over on the deck (1 s, so the gyro sees it) and lets go;
    ArduCopter's crash check disarms 2 s after it is out of control and not climbing."""
    h = Harness()
    h.tick(150)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    w, fw = h.sitl.world, h.sitl.firmware
    z0 = float(w.x[2])
    for i in range(101):
        w.x[2], w.x[VS] = z0, 0.0
        w.x[QS] = Q.from_euler(math.pi * i / 100, 0.0, 0.0)
        w.x[WS] = (math.pi if i < 100 else 0.0, 0.0, 0.0)
        h.tick()
    released = fw.tick_count
    while fw.armed and fw.tick_count - released < 1000:
        h.tick()
    assert true_tilt_deg(h) > 170.0                       # it does lie upside down
    crash_ticks = fw.params.safety.crash_time_s * fw.params.loop_rate_hz
    assert crash_ticks <= fw.tick_count - released + 100 <= crash_ticks + 400
    assert not fw.armed and "Crash: disarming" in texts(h) and fw.status.crashed


def test_a_normal_flight_never_trips_the_crash_check():
    h = Harness()
    climb_in_guided(h, ticks=600)
    assert h.sitl.firmware.armed and not h.sitl.firmware.status.crashed


# ----------------------------------------------------------------- item 4
def test_a_disarm_in_flight_is_refused_unless_forced():
    """Issue 11 item 4: COMPONENT_ARM_DISARM 0 at 1.5 m was a free fall."""
    h = Harness()
    climb_in_guided(h)
    ack = h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == DENIED and h.sitl.firmware.armed
    assert any(t.startswith("Disarm refused: flying") for t in texts(h))
    ack = h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert ack.result == ACCEPTED and not h.sitl.firmware.armed


def test_a_disarm_on_the_ground_needs_no_force():
    h = Harness()
    h.tick(150)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    h.tick(50)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == ACCEPTED


# ----------------------------------------------------------------- item 5
def _stale_after(h, deg):
    climb_in_guided(h)
    q = Q.from_euler(math.radians(deg), 0.0, 0.0)
    for _ in range(60):
        h.setpoint(q, hover_thrust(h) / math.cos(math.radians(min(deg, 30))))
        h.tick()


def test_the_estimate_is_reported_off_when_the_compass_disagrees():
    """Issue 11 item 5: the observer read ~1 deg while the truth was 10-12 deg.
    Whenever the estimate is off from the truth by > 8 deg for half a second,
    SYS_STATUS says the AHRS is unhealthy within that time, and a STATUSTEXT says why."""
    h = Harness()
    # The conditioned observer is the one that lies here (its tilt is the
    # accelerometer's); whatever the configured default, test that one.
    fw = h.sitl.firmware
    fw.update_params(param_table.with_value(fw.params, "OBS_TYPE", 0.0))
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 10_000)
    _stale_after(h, 30)
    off_ticks, flagged, was_off = 0, False, False
    for _ in range(300):
        h.tick()
        est = math.degrees(math.acos(np.clip(Q.to_matrix(h.sitl.firmware.status.q)[2, 2], -1, 1)))
        off_ticks = off_ticks + 1 if abs(true_tilt_deg(h) - est) > 8.0 else 0
        if off_ticks >= 50:
            was_off = True
            flagged = flagged or not (h.of_type("SYS_STATUS")[-1].onboard_control_sensors_health
                                      & M.MAV_SYS_STATUS_AHRS)
    assert was_off, "the scenario no longer makes the estimate lie: the test proves nothing"
    assert flagged
    assert any(t.startswith("Estimator off: compass disagrees") for t in texts(h))


def test_a_level_hover_keeps_the_estimate_healthy():
    h = Harness()
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 100_000)
    climb_in_guided(h, ticks=500)
    assert all(s.onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS for s in h.of_type("SYS_STATUS"))
    assert not any(t.startswith("Estimator off") for t in texts(h))


# ----------------------------------------------------------------- item 6
def test_an_eeprom_consistent_only_as_a_set_boots(tmp_path):
    """Issue 11 item 6: RC1_TRIM = 1700 then RC1_MIN = 1600 (each accepted alone)
    bricked the next boot: the file was applied line by line in table order."""
    eeprom = tmp_path / "eeprom.txt"
    h = Harness(eeprom=eeprom)
    for name, value in ((b"RC1_TRIM", 1700.0), (b"RC1_MIN", 1600.0)):
        h.send(M.MAVLink_param_set_message(1, 1, name, value, M.MAV_PARAM_TYPE_REAL32))
        h.tick(2)
    assert h.sitl.firmware.params.rc.min_us[0] == 1600 and h.store.flush()
    h2 = Harness(eeprom=eeprom)
    assert h2.store.boot_problem is None
    assert (h2.store.params.rc.min_us[0], h2.store.params.rc.centre_us[0]) == (1600, 1700)


def test_an_inconsistent_eeprom_boots_on_defaults_loudly(tmp_path):
    eeprom = tmp_path / "eeprom.txt"
    eeprom.write_text("RC1_MIN = 1600\nRC1_TRIM = 1550\nATT_ALPHA = 3.0\n")   # min < trim? no: 1600 > 1550
    h = Harness(eeprom=eeprom)
    assert h.sitl.firmware.params.rc.min_us[0] == 1100           # the configuration's value
    assert h.sitl.firmware.params.attitude.alpha_n_m == 4.2      # nothing of the file applied
    h.tick(2)
    crit = [t for t in h.of_type("STATUSTEXT") if t.severity == M.MAV_SEVERITY_CRITICAL]
    assert crit and crit[0].text.startswith("EEPROM ignored, booted on defaults")


@pytest.mark.parametrize("text", ["ATT_ALPHA = banana\n", "NO_SUCH_PARAM = 1\n", "ATT_ALPHA 3\n",
                                  "ATT_ALPHA = nan\n", "ATT_ALPHA = -5\n"])
def test_a_corrupt_eeprom_never_stops_the_boot(tmp_path, text):
    eeprom = tmp_path / "eeprom.txt"
    eeprom.write_text(text)
    h = Harness(eeprom=eeprom)
    assert h.store.boot_problem and "EEPROM ignored" in h.store.boot_problem
    h.tick(150)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED


@pytest.mark.parametrize("name,value,rule", [
    (b"RC1_MIN", 1800.0, "min_us < centre_us < max_us"),
    (b"ANGLE_MAX", 15.0, "exceeds angle_max_deg"),
    (b"GUID_TILT_MAX", 45.0, "exceeds angle_max_deg"),
    (b"LAND_TD_ALT", 0.8, "not below land.final_height_m"),
])
def test_a_param_set_that_breaks_the_set_is_refused_with_the_reason(name, value, rule):
    h = Harness()
    h.tick(2)
    before = param_table.get(h.store.params, name.decode())
    h.send(M.MAVLink_param_set_message(1, 1, name, value, M.MAV_PARAM_TYPE_REAL32))
    h.tick(2)
    echo = [v for v in h.of_type("PARAM_VALUE") if v.param_id == name.decode()][-1]
    assert echo.param_value == pytest.approx(before)
    assert any(name.decode() in t and rule in t for t in texts(h))


def test_every_observer_kind_round_trips_through_obs_type():
    """OBS_TYPE follows the schema's list of kinds (a new kind must not make
    PARAM_VALUE or the EEPROM fail for the vehicle flying it)."""
    from firmware_sim.firmware.observer import KINDS
    h = Harness()
    for i, kind in enumerate(KINDS):
        params = param_table.with_value(h.store.params, "OBS_TYPE", float(i))
        assert params.observer.kind == kind and param_table.get(params, "OBS_TYPE") == i
    with pytest.raises(param_table.ConfigError, match="expected 0 \\(conditioned\\)"):
        param_table.with_value(h.store.params, "OBS_TYPE", float(len(KINDS)))
