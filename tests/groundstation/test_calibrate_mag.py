"""Magnetometer calibration (thesis 3.2.2) against the parameters that made the data.

Synthetic readings: the Thunder Bay field rotated into uniformly random body
attitudes, distorted by (3.1) with Table 3.2's or Table 3.3's parameters,
plus the HMC5883L's 2 mG noise and its 1/1090 G quantisation.  The fit must
return those parameters (the truth), not merely something self-consistent.
"""
import dataclasses
import math

import numpy as np
import pytest

from flightmath.magnetometer_model import (CALIBRATION_FIELDS, CALIBRATION_LIMITS,
                                          THUNDER_BAY_FIELD_NED_GAUSS, soft_iron_matrix)
from groundstation import cli
from groundstation.calibrate import mag, mag_csv
from groundstation.sitl import Emulator

M_I = np.array(THUNDER_BAY_FIELD_NED_GAUSS)
FIELD = float(np.linalg.norm(M_I))
TABLES = {   # thesis Table 3.2 (motors off) and Table 3.3 (motors on): E, rho, xi
    "3.2": ((0.6891, 0.6811, 0.6705), (-0.0357, 0.0377, -0.0239), (0.0307, 0.0136, 0.1366)),
    "3.3": ((0.7755, 0.7583, 0.6833), (-0.0421, 0.0078, -0.0464), (0.0952, 0.0045, 0.0854)),
}


def random_rotations(rng, n):
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def true_body_field(rng, n, cap_deg=180.0):
    """``R^T m_I`` for random attitudes whose body field lies within ``cap_deg`` of body +z."""
    out = np.empty((0, 3))
    while len(out) < n:
        r = random_rotations(rng, 4 * n)
        m = np.einsum("nji,j->ni", r, M_I)
        out = np.vstack([out, m[m[:, 2] / FIELD >= math.cos(math.radians(cap_deg))]])
    return out[:n]


def readings(rng, m_body, e, rho, xi, noise=0.002):
    raw = m_body @ soft_iron_matrix(e, rho).T + np.asarray(xi)          # (3.1)
    raw = raw + noise * rng.standard_normal(raw.shape)
    return np.round(raw * 1090.0) / 1090.0                              # HMC5883L gain 1


@pytest.mark.parametrize("table", sorted(TABLES))
def test_fit_recovers_the_thesis_tables(table):
    rng = np.random.default_rng(32 if table == "3.2" else 33)
    e, rho, xi = TABLES[table]
    m_body = true_body_field(rng, 1500)
    res = mag.fit(readings(rng, m_body, e, rho, xi), FIELD)
    c = res.calibration
    err_e = np.max(np.abs(np.subtract(c.scale, e)))
    err_rho = np.max(np.abs(np.subtract(c.misalignment_rad, rho)))
    err_xi = np.max(np.abs(np.subtract(c.offset_gauss, xi)))
    ratio = res.magnitude_std_before / res.magnitude_std_after
    print(f"Table {table}: |dE| {err_e:.5f}  |drho| {err_rho:.5f} rad  |dxi| {err_xi * 1000:.3f} mG  "
          f"spread {res.magnitude_std_before * 1000:.1f} -> {res.magnitude_std_after * 1000:.2f} mG "
          f"(x{ratio:.1f}), coverage {res.coverage:.2f}")
    assert err_e <= 0.01 and err_rho <= 0.01 and err_xi <= 0.005
    assert ratio >= 10.0
    # The corrected readings are the true body field (the truth, not the fit's own residual).
    corrected = c.correct(readings(rng, m_body[:200], e, rho, xi, noise=0.0))
    assert np.max(np.linalg.norm(corrected - m_body[:200], axis=1)) < 0.004


def test_hard_iron_fits_the_offsets_only():
    rng = np.random.default_rng(34)
    e, rho, xi = TABLES["3.3"]
    res = mag.fit(readings(rng, true_body_field(rng, 1500), e, rho, xi), FIELD, hard_iron=True)
    assert res.calibration.scale == (1.0, 1.0, 1.0)                   # K_m = I (thesis)
    assert res.calibration.misalignment_rad == (0.0, 0.0, 0.0)
    assert np.max(np.abs(np.subtract(res.calibration.offset_gauss, xi))) <= 0.005
    # The sphere radius is the mean scale times |m_I| (E ~ 0.74 here).
    assert res.sphere_radius_gauss / FIELD == pytest.approx(np.mean(e), abs=0.02)


def test_coverage_measure():
    rng = np.random.default_rng(35)
    assert mag.coverage(true_body_field(rng, 3000)) == 1.0
    half = mag.coverage(true_body_field(rng, 3000, cap_deg=90.0))
    assert 0.45 <= half <= 0.65     # cells straddling the equator count too
    assert mag.coverage(np.tile([0.0, 0.0, 1.0], (500, 1))) == 0.01


def test_too_little_coverage_is_refused_saying_how_much():
    rng = np.random.default_rng(36)
    e, rho, xi = TABLES["3.3"]
    m = readings(rng, true_body_field(rng, 1500, cap_deg=60.0), e, rho, xi)
    with pytest.raises(mag.CalibrationError, match=r"too little coverage: .* into (2|3)\d% .*need 50%"):
        mag.fit(m, FIELD)


def test_too_few_samples_is_refused():
    rng = np.random.default_rng(37)
    e, rho, xi = TABLES["3.3"]
    m = readings(rng, true_body_field(rng, 999), e, rho, xi)
    with pytest.raises(mag.CalibrationError, match="too few samples: 999, need at least 1000"):
        mag.fit(m, FIELD)


@pytest.mark.slow
def test_degenerate_fit_is_refused():
    """Turned about one axis only: the readings trace a circle, which fits any
    ellipsoid through it.  Even with the coverage check off, the fit says so."""
    rng = np.random.default_rng(38)
    e, rho, xi = TABLES["3.3"]
    yaw = rng.uniform(0, 2 * np.pi, 1500)
    m_body = np.column_stack([M_I[0] * np.cos(yaw) + M_I[1] * np.sin(yaw),
                              -M_I[0] * np.sin(yaw) + M_I[1] * np.cos(yaw),
                              np.full_like(yaw, M_I[2])])
    with pytest.raises(mag.CalibrationError, match="degenerate fit"):
        mag.fit(readings(rng, m_body, e, rho, xi), FIELD, min_coverage=0.0)


def test_matrix_parameters_round_trip():
    for e, rho, _ in TABLES.values():
        back = mag.params_from_matrix(soft_iron_matrix(e, rho))
        assert np.allclose(back.scale, e) and np.allclose(back.misalignment_rad, rho)


@pytest.mark.parametrize("field", CALIBRATION_FIELDS)
def test_what_the_fit_refuses_the_vehicle_refuses_and_the_rest_it_takes(field):
    """At every limit of every field, just inside, on it and just outside: the fit check
    passes exactly the values the firmware takes when the collector's --send sets them
    as parameters, and each parameter lands in the field and axis it names."""
    from firmware_sim import configs
    from firmware_sim.firmware.param_table import with_value
    from flightmath.params import ConfigError
    from groundstation.calibrate.mag_collect import calibration_params
    params = configs.load_firmware()
    checked = 0
    for edge in CALIBRATION_LIMITS[field].values():
        for value in (math.nextafter(edge, -math.inf), edge, math.nextafter(edge, math.inf)):
            for axis in range(3):
                vals = list(getattr(mag.MagCalibration(), field))
                vals[axis] = value
                cal = dataclasses.replace(mag.MagCalibration(), **{field: tuple(vals)})
                try:
                    mag._check_bounds(cal)
                    fit_ok = True
                except mag.CalibrationError as exc:
                    assert f"{field}[{axis}]" in str(exc)
                    fit_ok = False
                fw, vehicle_ok = params, True
                try:
                    for name, v in calibration_params(cal).items():
                        fw = with_value(fw, name, v)
                except ConfigError:
                    vehicle_ok = False
                assert fit_ok == vehicle_ok, (field, axis, value)
                if vehicle_ok:
                    assert getattr(fw.mag_calibration, field) == tuple(vals)
                checked += fit_ok
    # Per edge and axis: two values pass where the edge itself is allowed, one where it is not.
    assert checked == 3 * sum(1 if k in ("gt", "lt") else 2 for k in CALIBRATION_LIMITS[field])


# ----------------------------------------------------------------- files and CLI
@pytest.fixture
def table33_csv(tmp_path):
    rng = np.random.default_rng(39)
    e, rho, xi = TABLES["3.3"]
    path = tmp_path / "mag.csv"
    mag_csv.write_samples(path, readings(rng, true_body_field(rng, 1200), e, rho, xi))
    return path


@pytest.mark.slow
def test_cli_writes_a_firmware_config_the_firmware_loads(table33_csv, tmp_path, capsys):
    from firmware_sim import configs
    out, png = tmp_path / "fw.toml", tmp_path / "mag.png"
    assert cli.main(["calibrate", "mag", "--csv", str(table33_csv), "--out", str(out),
                     "--plot", str(png)]) == 0
    printed = capsys.readouterr().out
    assert "0.77" in printed and "coverage 100%" in printed
    fw = configs.load_firmware(out)
    default = configs.load_firmware()
    e, rho, xi = TABLES["3.3"]
    assert np.allclose(fw.mag_calibration.scale, e, atol=0.01)
    assert np.allclose(fw.mag_calibration.misalignment_rad, rho, atol=0.01)
    assert np.allclose(fw.mag_calibration.offset_gauss, xi, atol=0.005)
    assert dataclasses.replace(fw, mag_calibration=default.mag_calibration) == default
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw.toml", "mag.csv", "mag.png"]


@pytest.mark.parametrize("body, why", [
    ("mx,my,mz\n0.1,0.2,0.3\n0.1,0.2\n", r"line 3: expected 3 columns \(mx,my,mz\), got 2"),
    ("mx,my,mz\n0.1,0.2,0.3\n0.1,abc,0.3\n", r"line 3: not a number"),
    ("0.1,0.2,0.3\n0.1,nan,0.3\n", r"line 2: not a finite number"),
    ("mx,my,mz\n0.1,0.2,0.3,0.4\n", r"line 2: expected 3 columns"),
    ("mx,my,mz\n", r"no samples"),
])
def test_bad_csv_names_file_and_line_and_writes_nothing(tmp_path, capsys, body, why):
    bad = tmp_path / "bad.csv"
    bad.write_text(body)
    out = tmp_path / "fw.toml"
    assert cli.main(["calibrate", "mag", "--csv", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    import re
    assert re.search(why, err), err
    assert not out.exists()


def test_cli_refuses_few_samples_and_writes_nothing(tmp_path, capsys):
    rng = np.random.default_rng(40)
    e, rho, xi = TABLES["3.3"]
    path = tmp_path / "few.csv"
    mag_csv.write_samples(path, readings(rng, true_body_field(rng, 300), e, rho, xi))
    out, png = tmp_path / "fw.toml", tmp_path / "p.png"
    assert cli.main(["calibrate", "mag", "--csv", str(path), "--out", str(out),
                     "--plot", str(png)]) == 2
    err = capsys.readouterr().err
    assert "too few samples: 300" in err and "no calibration written" in err
    assert not out.exists() and not png.exists()


# ------------------------------------------------- end to end: emulator, fit, fly
@pytest.fixture(scope="module")
def tumble_session(tmp_path_factory):
    """``firmware-sim --tumble`` with an *uncalibrated* firmware (K_m = I, xi = 0):
    its SCALED_IMU is then what the chip reads, distorted by sensors.toml's
    Table 3.3; ``groundstation calibrate mag --connect ... --send`` collects,
    fits, writes the TOML and sets the vehicle's MAGCAL_* parameters."""
    import sys
    import time
    from groundstation.calibrate.commands import DEFAULT_FIRMWARE
    from groundstation.calibrate.toml_out import write_config_with_table
    d = tmp_path_factory.mktemp("tumble")
    uncal = d / "uncalibrated.toml"
    write_config_with_table(DEFAULT_FIRMWARE, uncal, "mag_calibration",
                            mag.MagCalibration().as_table())
    # Real time (as a person would calibrate): 1000 readings at 50 Hz take 20 s.
    em = Emulator([sys.executable, "-m", "firmware_sim.cli", "--tumble", "--tumble-start",
                   "1.2", "--tcp", "0", "--seed", "21", "--firmware", str(uncal)])
    try:
        port = int(em.wait_ready()["tcp"].rsplit(":", 1)[1])
        out, csv = d / "calibrated.toml", d / "samples.csv"
        t0 = time.perf_counter()
        code = cli.main(["calibrate", "mag", "--connect", f"tcp:127.0.0.1:{port}", "--save", str(csv),
                         "--out", str(out), "--send", "--timeout", "60"])
        print(f"collect + fit + send: {time.perf_counter() - t0:.1f} s")
        assert code == 0
        yield {"port": port, "out": out, "csv": csv, "uncal": uncal}
    finally:
        em.stop(5.0)


@pytest.mark.slow
def test_tumble_collect_fit_and_send_against_the_emulator(tumble_session):
    """The fit of readings collected over the link recovers the world's
    distortion (sensors.toml), and once sent, the running firmware's field
    has the constant magnitude |m_I| while the hand keeps turning it."""
    import time
    from firmware_sim import configs
    from groundstation.link.client import VehicleClient
    truth = configs.load_sensors().mag
    fw = configs.load_firmware(tumble_session["out"])
    cal = fw.mag_calibration
    errs = (np.max(np.abs(np.subtract(cal.scale, truth.scale_e))),
            np.max(np.abs(np.subtract(cal.misalignment_rad, truth.misalignment_rho_rad))),
            np.max(np.abs(np.subtract(cal.offset_gauss, truth.offset_xi_gauss))))
    print(f"from the emulator: |dE| {errs[0]:.5f} |drho| {errs[1]:.5f} |dxi| {errs[2] * 1000:.3f} mG")
    assert errs[0] <= 0.01 and errs[1] <= 0.01 and errs[2] <= 0.005
    raw = mag_csv.read_samples(tumble_session["csv"])
    assert len(raw) >= 1000
    before = float(np.std(np.linalg.norm(raw, axis=1)))
    rows = []
    with VehicleClient(f"tcp:127.0.0.1:{tumble_session['port']}") as gcs:
        gcs.wait_heartbeat(timeout_s=5)
        assert gcs.set_param("MAGCAL_XI_Z", cal.offset_gauss[2]) == pytest.approx(
            cal.offset_gauss[2], abs=1e-6)                        # sent and kept
        gcs.add_listener(lambda m, _t: rows.append((m.xmag, m.ymag, m.zmag))
                         if m.get_type() == "SCALED_IMU" else None)
        gcs.request_message_interval("SCALED_IMU", 50)
        deadline = time.monotonic() + 5.0
        while len(rows) < 120 and time.monotonic() < deadline:
            time.sleep(0.1)
    live = np.linalg.norm(np.array(rows[5:], float) / 1000.0, axis=1)
    print(f"|m| spread on the vehicle: {before * 1000:.1f} mG uncalibrated, "
          f"{live.std() * 1000:.2f} mG calibrated ({len(live)} readings), mean {live.mean():.4f} G")
    assert len(live) > 100
    assert live.std() < before / 10 and abs(live.mean() - FIELD) < 0.005


def _fly(firmware_toml, seed=5, yaw0_deg=50.0):
    """Take off and hover in ALT_HOLD; per mag reading, the heading error the
    firmware's corrected field implies (true attitude), and the observer's yaw error."""
    from firmware_sim import configs
    from firmware_sim.sitl import PilotInput, Sitl, position_holding_pilot
    from firmware_sim.world.world import InitialPose
    from flightmath.quaternion import to_euler, to_matrix
    world = configs.load_world()
    world = dataclasses.replace(world, initial=InitialPose(euler_deg=(0.0, 0.0, yaw0_deg)))
    sitl = Sitl(configs.load_vehicle(), configs.load_firmware(firmware_toml), world,
                configs.load_sensors(), seed=seed)
    script = [(2.0, PilotInput(mode_switch=0.0), False),
              (3.2, PilotInput(yaw=1.0, mode_switch=0.0), False),          # arm
              (4.0, PilotInput(throttle=0.5, mode_switch=0.0), False),
              (6.0, PilotInput(throttle=0.8, mode_switch=0.0), True),       # climb
              (10.0, PilotInput(throttle=0.5, mode_switch=0.0), True)]      # hover
    home = sitl.world.x[0:3].copy()
    mag_err, yaw_err, reads, flying = [], [], 0, False
    for until, pilot, hold in script:
        while sitl.world.t_s < until - 1e-9:
            p = position_holding_pilot(pilot, sitl.world.truth, home) if hold and sitl.world.truth else pilot
            sitl.step(p)
            st, q = sitl.firmware.status, sitl.world.truth.q[-1]
            flying = flying or sitl.height_above_surface_m() > 0.5
            if st.mag_reads > reads and until > 6.0:
                reads = st.mag_reads
                h = to_matrix(q) @ st.mag_gauss                    # should be m_I
                err = math.atan2(h[1], h[0]) - math.atan2(M_I[1], M_I[0])
                mag_err.append(math.degrees(math.atan2(math.sin(err), math.cos(err))))
                e = to_euler(st.q)[2] - to_euler(q)[2]
                yaw_err.append(math.degrees(math.atan2(math.sin(e), math.cos(e))))
    assert flying
    return np.abs(mag_err), np.abs(yaw_err[-50:])


@pytest.mark.slow
def test_firmware_flies_with_the_written_calibration(tumble_session):
    """The TOML the tool wrote, flown: the emulated magnetometer's distortion is
    gone (heading from the corrected field within a few degrees, the residual
    being the motor-current field the calibration cannot know), and the observer
    finds the true heading; uncalibrated, both are tens of degrees off."""
    cal_mag, cal_yaw = _fly(tumble_session["out"])
    raw_mag, raw_yaw = _fly(tumble_session["uncal"])
    print(f"heading from mag: calibrated mean {cal_mag.mean():.2f} max {cal_mag.max():.2f} deg, "
          f"uncalibrated mean {raw_mag.mean():.1f} max {raw_mag.max():.1f} deg; observer yaw error at the end: {cal_yaw.max():.2f} vs "
          f"{raw_yaw.max():.1f} deg")
    assert cal_mag.max() < 5.0 and cal_mag.mean() < 2.0 and raw_mag.mean() > 10.0
    assert cal_yaw.max() < 3.0 and raw_yaw.min() > 10.0


def test_cli_hard_iron_writes_offsets_only(table33_csv, tmp_path):
    from firmware_sim import configs
    out = tmp_path / "hi.toml"
    assert cli.main(["calibrate", "mag", "--csv", str(table33_csv), "--hard-iron",
                     "--out", str(out)]) == 0
    cal = configs.load_firmware(out).mag_calibration
    assert cal.scale == (1.0, 1.0, 1.0) and cal.misalignment_rad == (0.0, 0.0, 0.0)
    assert np.allclose(cal.offset_gauss, TABLES["3.3"][2], atol=0.005)


def test_cli_refuses_low_coverage_saying_how_much(tmp_path, capsys):
    rng = np.random.default_rng(41)
    e, rho, xi = TABLES["3.3"]
    path = tmp_path / "cap.csv"
    mag_csv.write_samples(path, readings(rng, true_body_field(rng, 1200, cap_deg=50.0), e, rho, xi))
    out = tmp_path / "fw.toml"
    assert cli.main(["calibrate", "mag", "--csv", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "too little coverage" in err and "need 50%" in err
    assert not out.exists()


def test_config_writer_keeps_everything_else(tmp_path):
    """More layouts (dotted, inline, multi-line, split tables): test_calibrate_toml_out.py."""
    from groundstation.calibrate.toml_out import write_config_with_table
    base = tmp_path / "base.toml"
    base.write_text('a = 1  # keep me\n\n[mag_calibration]  # old\nscale = [1, 1, 1]\n'
                    'extra = 2\n\n[b]\nc = "x"\n')
    out = tmp_path / "out.toml"
    write_config_with_table(base, out, "mag_calibration", {"scale": [0.5, 0.6, 0.7]})
    assert out.read_text() == ('a = 1  # keep me\n\n[mag_calibration]  # old\nscale = [0.5, 0.6, 0.7]\n'
                               'extra = 2\n\n[b]\nc = "x"\n')
    assert sorted(p.name for p in tmp_path.iterdir()) == ["base.toml", "out.toml"]   # no temp files
