"""The firmware flying the simulated vehicle: stabilize, altitude hold, land, arming."""
import math

import numpy as np
import pytest

from firmware_sim import configs
from firmware_sim.firmware.config import MODE_ALT_HOLD, MODE_LAND, MODE_STABILIZE
from firmware_sim.sitl import PilotInput, Segment, Sitl, demo_script, summarise


@pytest.fixture(scope="module")
def cfg():
    return (configs.load_vehicle(), configs.load_firmware(), configs.load_world(),
            configs.load_sensors())


def tilt_deg(rec):
    r, p = rec.euler_true_rad[:2]
    return math.degrees(math.acos(math.cos(r) * math.cos(p)))


def test_stabilize_at_hover_throttle_holds_level_for_60_s(cfg):
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=11)
    hover = vehicle.hover_omega_rad_s / vehicle.rotors.omega_max_rad_s  # stick linear in w (4.15)
    script = [Segment(2.0, PilotInput(mode_switch=-1.0), "wait"),
              Segment(3.2, PilotInput(yaw=1.0, mode_switch=-1.0), "arm"),
              Segment(4.5, PilotInput(throttle=hover + 0.03, mode_switch=-1.0), "lift"),
              Segment(64.5, PilotInput(throttle=hover, mode_switch=-1.0), "hold")]
    result = sitl.run(script)
    hold = [r for r in result.records if r.label == "hold"]
    assert all(r.armed and r.mode == MODE_STABILIZE for r in hold)
    assert hold[-1].t_s - hold[0].t_s >= 59.9
    airborne = [r for r in hold if r.height_above_surface_m > 0.05]
    assert len(airborne) > 0.9 * len(hold)          # it really flew, not sat on the deck
    worst = max(tilt_deg(r) for r in hold)
    print(f"stabilize 60 s: max true tilt {worst:.3f} deg")
    assert worst < 1.0


def test_demo_flight_takes_off_holds_height_lands_and_disarms(cfg):
    """The demo flight over a deck wide enough that the (uncontrolled, no-GPS)
    horizontal drift never carries the sonar over the deck's edge."""
    import dataclasses
    vehicle, fw, world, sensors = cfg
    wide = dataclasses.replace(world, platform=dataclasses.replace(world.platform, half_size_m=10.0))
    sitl = Sitl(vehicle, fw, wide, sensors, seed=3)
    result = sitl.run(demo_script(hover_s=6.0))
    s = summarise(result)
    hover = [r for r in result.records if r.label == "hover"]
    assert "Arming motors" in s["messages"] and "Landed: disarming" in s["messages"]
    assert s["disarmed_at_end"] and s["final_mode"] == "LAND"
    heights = np.array([r.height_above_surface_m for r in hover[100:]])
    assert heights.min() > 0.4                       # airborne all through the hover
    assert heights.std() < 0.05                      # altitude hold on the sonar
    assert s["hover_max_tilt_deg"] < 2.0
    assert 0.0 < s["touchdown_speed_m_s"] < 0.4      # final descent at 0.25 m/s


def test_same_seed_same_flight_different_seed_different_noise(cfg):
    vehicle, fw, world, sensors = cfg
    runs = []
    for seed in (5, 5, 6):
        sitl = Sitl(vehicle, fw, world, sensors, seed=seed)
        res = sitl.run(demo_script(hover_s=1.0)[:5])
        runs.append(np.array([r.position_ned_m for r in res.records]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_arming_refused_with_reasons(cfg):
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=1)
    sitl.step(PilotInput(mode_switch=-1.0))
    assert sitl.firmware.arm() == ["gyro calibration in progress: keep the vehicle still"]
    for _ in range(150):
        sitl.step(PilotInput(throttle=0.5, mode_switch=-1.0))
    reasons = sitl.firmware.arm()
    assert reasons and reasons[0].startswith("throttle not low")
    assert not sitl.firmware.armed
    assert sitl.firmware.status.last_message.startswith("Arm: throttle not low")
    for _ in range(10):
        sitl.step(PilotInput(throttle=0.0, mode_switch=-1.0))
    assert sitl.firmware.arm() == [] and sitl.firmware.armed


def test_arming_refused_when_tilted(cfg):
    import dataclasses
    vehicle, fw, world, sensors = cfg
    tilted = dataclasses.replace(world, initial=dataclasses.replace(world.initial,
                                                                    euler_deg=(15.0, 0.0, 0.0)))
    sitl = Sitl(vehicle, fw, tilted, sensors, seed=1)
    for _ in range(300):
        sitl.step(PilotInput(mode_switch=-1.0))
    reasons = sitl.firmware.arm()
    assert any(r.startswith("not level") for r in reasons)


def test_stick_arm_and_disarm_and_mode_switch(cfg):
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=2)
    res = sitl.run([Segment(1.5, PilotInput(mode_switch=-1.0)),
                    Segment(2.0, PilotInput(yaw=1.0, mode_switch=-1.0))])   # held 0.5 s: not yet
    assert not sitl.firmware.armed
    sitl.run([Segment(3.1, PilotInput(yaw=1.0, mode_switch=-1.0))])          # now > 1 s
    assert sitl.firmware.armed
    sitl.run([Segment(3.5, PilotInput(mode_switch=0.0))])
    assert sitl.firmware.mode == MODE_ALT_HOLD
    sitl.run([Segment(3.7, PilotInput(mode_switch=1.0))])
    assert sitl.firmware.mode == MODE_LAND
    sitl.run([Segment(5.0, PilotInput(yaw=-1.0, mode_switch=-1.0))])
    assert not sitl.firmware.armed
    assert res.records  # the run produced a log


def test_sub_rates_come_from_the_tick_counter(cfg):
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=4)
    for _ in range(1000):
        sitl.step(PilotInput(mode_switch=-1.0))
    st = sitl.firmware.status
    # 10 s: the 50 Hz magnetometer task runs on every 2nd tick, the 20 Hz sonar
    # task on every 5th, and each finds a fresh sample from its chip.
    assert st.mag_reads == pytest.approx(500, abs=1)
    assert st.sonar_reads == pytest.approx(200, abs=1)


def test_firmware_sees_the_calibrated_field(cfg):
    """Raw HMC5883L counts, distorted by Table 3.3, come out as R^T m_I after (3.2)."""
    from flightmath import quaternion as Q
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=4)
    for _ in range(200):
        sitl.step(PilotInput(mode_switch=-1.0))
    truth = Q.rotate_inv(sitl.world.truth.q[-1], np.array(world.mag_field_ned_gauss))
    np.testing.assert_allclose(sitl.firmware.status.mag_gauss, truth, atol=0.01)


def test_touchdown_is_detectable_from_the_world(cfg):
    vehicle, fw, world, sensors = cfg
    sitl = Sitl(vehicle, fw, world, sensors, seed=4)
    sitl.step(PilotInput())
    assert sitl.world.contact_force_n() == pytest.approx(vehicle.mass_kg * 9.81, rel=0.05)
    res = sitl.run(demo_script(hover_s=1.0)[:5])
    assert sitl.world.contact_force_n() == 0.0 and res.records[-1].height_above_surface_m > 0.3


def test_realtime_run_keeps_pace_without_overruns(cfg):
    import time
    vehicle, fw, world, sensors = cfg
    Sitl(vehicle, fw, world, sensors, seed=4).run([Segment(0.2, PilotInput())])  # compile
    sitl = Sitl(vehicle, fw, world, sensors, seed=4, realtime=True)
    start = time.monotonic()
    res = sitl.run([Segment(1.5, PilotInput(mode_switch=0.0))])
    wall = time.monotonic() - start
    # A late tick re-anchors the deadlines (the lost time is gone), so the wall time
    # is 1.5 s plus what was lost; a core eaten by another process may steal a few.
    assert 1.45 <= wall <= 2.0
    assert res.overruns <= 5
