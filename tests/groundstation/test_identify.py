"""Model identification (thesis 4.4) against the values the simulation was built with.

The hover log is what a ground station records from the emulator: the
endpoint's MAVLink bytes, written as a ``.tlog``; the answer must be the
``thrust_coeff`` of configs/vehicle.toml that the world's rotors use.
"""
import math

import numpy as np
import pytest

from flightmath.mavlink_codec import make_codec, mavlink as M
from groundstation import cli
from groundstation.calibrate import identify
from groundstation.link.tlog import TlogWriter

T0_US = 1_700_000_000_000_000


def sitl_tlog(path, script, seed=7):
    """Fly ``script`` ([(until_s, PilotInput, hold_position)]) in SITL; log the vehicle's telemetry."""
    from firmware_sim import configs
    from firmware_sim.firmware.endpoint import Endpoint
    from firmware_sim.firmware.param_table import ParamStore
    from firmware_sim.sitl import Sitl, position_holding_pilot
    vehicle, fw = configs.load_vehicle(), configs.load_firmware()
    sitl = Sitl(vehicle, fw, configs.load_world(), configs.load_sensors(), seed=seed)
    sitl.attach_endpoint(Endpoint(sitl.firmware, ParamStore(fw)))
    gcs, parser = make_codec(255, 190), make_codec(255, 190)
    requests = [gcs.encode(M.MAVLink_request_data_stream_message(1, 1, stream, hz, 1))
                for stream, hz in ((M.MAV_DATA_STREAM_RC_CHANNELS, 10),
                                   (M.MAV_DATA_STREAM_EXTRA1, 10),
                                   (M.MAV_DATA_STREAM_EXTRA3, 20))]
    rx = b"".join(requests)
    home = sitl.world.x[0:3].copy()
    with TlogWriter(path) as log:
        for packet in requests:                            # what the ground station sent
            log.write(packet, t_unix_us=T0_US)
        for until, pilot, hold in script:
            while sitl.world.t_s < until - 1e-9:
                p = (position_holding_pilot(pilot, sitl.world.truth, home)
                     if hold and sitl.world.truth is not None else pilot)
                tx = sitl.step(p, rx)
                rx = b""
                for msg in parser.parse_buffer(tx) or []:
                    log.write(msg.get_msgbuf(), t_unix_us=T0_US + int(sitl.world.t_s * 1e6))
    return vehicle


def two_hovers():
    from firmware_sim.sitl import PilotInput
    return [(2.0, PilotInput(mode_switch=0.0), False),
            (3.2, PilotInput(yaw=1.0, mode_switch=0.0), False),           # arm on the sticks
            (4.0, PilotInput(throttle=0.5, mode_switch=0.0), False),
            (5.5, PilotInput(throttle=0.8, mode_switch=0.0), True),       # ALT_HOLD climb
            (10.0, PilotInput(throttle=0.5, mode_switch=0.0), True),      # hover 1
            (11.0, PilotInput(throttle=0.8, mode_switch=0.0), True),      # climb
            (15.5, PilotInput(throttle=0.5, mode_switch=0.0), True)]      # hover 2


@pytest.fixture(scope="module")
def hover_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("hover") / "hover.tlog"
    vehicle = sitl_tlog(path, two_hovers())
    return path, vehicle


def test_thrust_constant_from_a_sitl_hover_log(hover_log):
    path, vehicle = hover_log
    log = identify.read_flight_log(path)
    res = identify.thrust_constant(log, vehicle.mass_kg, vehicle.rotors)
    truth = vehicle.rotors.thrust_coeff
    rel = abs(res.b - truth) / truth
    print(f"b = {res.b:.4e} vs configured {truth:.4e}: error {rel * 100:.2f} % over "
          f"{len(res.segments)} hovers " + ", ".join(f"{s.t0_s:.1f}-{s.t1_s:.1f} s" for s in res.segments))
    assert len(res.segments) >= 2
    assert rel < 0.03
    # Each hover is in the air, not on the ground or in the climbs.
    assert all(s.t0_s > 4.0 and s.t1_s - s.t0_s >= 2.0 for s in res.segments)


def test_identify_thrust_cli(hover_log, capsys):
    path, vehicle = hover_log
    assert cli.main(["identify", "thrust", "--tlog", str(path)]) == 0
    out = capsys.readouterr().out
    b = float(out.strip().splitlines()[-1].split()[2])
    assert b == pytest.approx(vehicle.rotors.thrust_coeff, rel=0.03)


def test_a_log_without_hover_is_refused(tmp_path, capsys):
    from firmware_sim.sitl import PilotInput
    path = tmp_path / "ground.tlog"
    sitl_tlog(path, [(3.0, PilotInput(mode_switch=0.0), False)])
    assert cli.main(["identify", "thrust", "--tlog", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "no steady hover found" in err


def test_bad_tlogs_are_refused(tmp_path, capsys):
    empty = tmp_path / "hb.tlog"
    with TlogWriter(empty) as log:
        log.write(make_codec(1, 1).encode(M.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)), T0_US)
    with pytest.raises(identify.IdentifyError, match="no SERVO_OUTPUT_RAW"):
        identify.read_flight_log(empty)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(empty.read_bytes()[:-3])
    assert cli.main(["identify", "thrust", "--tlog", str(cut)]) == 2
    assert "truncated" in capsys.readouterr().err


def test_kappa_from_the_reactive_torque_of_the_world_model():
    """A torque stand in the physics: rotors 1 and 3 (same spin direction) at
    speed w, the others stopped, vehicle free in the air; the reactive torque is
    ``I_zz dOmega_z/dt`` and (4.19) with n = 2 must give the configured kappa."""
    from firmware_sim import configs
    from firmware_sim.world.dynamics import PhysicsParams, derivative, initial_state, param_vector
    vehicle = configs.load_vehicle()
    prm = param_vector(vehicle, PhysicsParams())
    far_platform = np.array([0.0, 0.0, 100.0, 100.0, 0.0, 0.0, 0.5])
    torques, speeds = [], []
    for w in (300.0, 500.0, 700.0):
        rotors = (w, 0.0, w, 0.0)
        x = initial_state(position_ned_m=(0.0, 0.0, -50.0), rotor_omega_rad_s=rotors)
        dx = derivative(x, rotors, prm, far_platform)
        torques.append(vehicle.airframe.inertia_kg_m2[2] * dx[12])
        speeds.append(w)
    res = identify.torque_constant(torques, speeds, rotors=2)
    assert res.kappa == pytest.approx(vehicle.rotors.torque_coeff, rel=1e-9)


def test_identify_torque_cli_reproduces_the_thesis_value(tmp_path, capsys):
    """kappa = 3.76e-7 (4.4.4) at three speeds, the torque a 4-rotor stand would read."""
    kappa, speeds = 3.76e-7, (400.0, 550.0, 700.0)
    args = ["identify", "torque"]
    for w in speeds:
        args += ["--sample", f"{4 * kappa * w * w!r},{w}"]
    assert cli.main(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert float(last.split()[2]) == pytest.approx(kappa, rel=1e-3)
    bad = tmp_path / "torque.csv"
    bad.write_text("torque_n_m,omega_rad_s\n0.24,400\n0.3,abc\n")
    assert cli.main(["identify", "torque", "--csv", str(bad)]) == 2
    assert f"{bad}: line 3: not a number" in capsys.readouterr().err
    assert cli.main(["identify", "torque", "--sample", "0.2,0"]) == 2
    assert "positive" in capsys.readouterr().err


def test_pwm_speeds_go_through_the_esc_curve(capsys):
    """--pwm: the speed column is the ESC pulse, (4.15): 1500 us is w_max/2 = 494 rad/s."""
    q = 4 * 3.76e-7 * 494.0 ** 2
    assert cli.main(["identify", "torque", "--pwm", "--sample", f"{q!r},1500"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert float(last.split()[2]) == pytest.approx(3.76e-7, rel=1e-6)
    assert math.isclose(494.0, 988.0 / 2)
