"""``firmware-sim replay-imu`` (firmware_sim/replay.py) against a synthetic truth.

The oracle: a known attitude trajectory integrated with scipy's Rotation from a
smooth body rate (still for the first 1.5 s, as the replay's initialisation
assumes), sampled at 200 Hz or at jittered irregular times; gyro = rate + bias
+ noise, accel = R^T (0, 0, -9.81) + noise, mag = R^T m_I + noise.  The
replay's output is compared with that truth, never with numbers the code
printed.
"""
import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim import replay as rp

G = 9.81
M_I = np.array([0.15550, -0.01036, 0.54601])  # gauss, NED (the firmware config's default)
TRUE_DIP_DEG = math.degrees(math.atan2(M_I[2], math.hypot(M_I[0], M_I[1])))
TRUE_DECLINATION_DEG = math.degrees(math.atan2(M_I[1], M_I[0]))
REPO = Path(__file__).resolve().parents[2]
HEADER = "t_s,gx,gy,gz,ax,ay,az,mx,my,mz"


# ----------------------------------------------------------------------------- oracle

def make_log(seconds=15.0, rate_hz=200.0, jitter=0.0, seed=0, mag_scale=1.0,
             bias=(0.004, -0.005, 0.003), gyro_noise=0.003, accel_noise=0.1, mag_noise=0.002,
             q0_euler_deg=(8.0, -6.0, 125.0)):
    """(t, truth Rotation body->NED per row, gyro, accel, mag).

    Row k's gyro is the true rate over (t_{k-1}, t_k], matching the replay's
    convention; with a smooth rate the choice is immaterial anyway.
    """
    rng = np.random.default_rng(seed)
    n = int(round(seconds * rate_hz))
    dt_nom = 1.0 / rate_hz
    steps = dt_nom * (1.0 + jitter * rng.uniform(-1.0, 1.0, n))
    t = 3.25 + np.concatenate([[0.0], np.cumsum(steps[1:])])  # does not start at 0
    env = np.clip((t - t[0] - 1.5) / 2.0, 0.0, 1.0)
    env = env * env * (3.0 - 2.0 * env)  # smoothstep: still, then a smooth wobble
    rate = 0.35 * env[:, None] * np.stack(
        [np.sin(0.9 * t), 0.8 * np.cos(0.6 * t), 0.6 * np.sin(0.35 * t + 1.0)], axis=1)
    rots = [Rotation.from_euler("ZYX", q0_euler_deg[::-1], degrees=True)]
    for k in range(1, n):
        rots.append(rots[-1] * Rotation.from_rotvec(rate[k] * (t[k] - t[k - 1])))
    truth = Rotation.concatenate(rots)
    inv = truth.inv()
    gyro = rate + np.asarray(bias) + gyro_noise * rng.standard_normal((n, 3))
    accel = inv.apply([0.0, 0.0, -G]) + accel_noise * rng.standard_normal((n, 3))
    mag = mag_scale * (inv.apply(M_I) + mag_noise * rng.standard_normal((n, 3)))
    return t, truth, gyro, accel, mag


def write_csv(path, t, gyro, accel, mag):
    data = np.column_stack([t, gyro, accel, mag])
    lines = [HEADER] + [",".join(repr(v) for v in row) for row in data.tolist()]
    Path(path).write_text("\n".join(lines) + "\n")


def read_output(path):
    lines = Path(path).read_text().splitlines()
    return lines[0], np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def tilt_err_deg(q_wxyz, truth):
    """Angle between the estimated and true body 'down' (roll/pitch, heading excluded)."""
    est = Rotation.from_quat(q_wxyz, scalar_first=True)
    d_est, d_true = est.inv().apply([0, 0, 1.0]), truth.inv().apply([0, 0, 1.0])
    return np.degrees(np.arccos(np.clip(np.sum(d_est * d_true, axis=-1), -1.0, 1.0)))


def heading_err_deg(q_wxyz, truth):
    """Difference of the heading (yaw of the body x axis in the NED horizontal plane)."""
    est = Rotation.from_quat(q_wxyz, scalar_first=True)
    fe, ft = est.apply([1.0, 0, 0]), truth.apply([1.0, 0, 0])
    d = np.arctan2(fe[:, 1], fe[:, 0]) - np.arctan2(ft[:, 1], ft[:, 0])
    return np.degrees(np.abs((d + np.pi) % (2 * np.pi) - np.pi))


def call(argv):
    parser = argparse.ArgumentParser(prog="replay-imu")
    rp.add_arguments(parser)
    return rp.run(parser.parse_args([str(a) for a in argv]))


def check_against_truth(out_path, t, truth, tilt_deg=1.0, heading_deg=3.0):
    header, rows = read_output(out_path)
    assert header == "t_s,qw,qx,qy,qz,bx,by,bz"
    assert rows.shape == (len(t), 8)
    np.testing.assert_array_equal(rows[:, 0], t)  # full precision: exact round trip
    q = rows[:, 1:5]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    late = t >= t[0] + 10.0
    assert tilt_err_deg(q[late], truth[late]).max() < tilt_deg
    assert heading_err_deg(q[late], truth[late]).max() < heading_deg
    # TRIAD start: no large opening transient (the vehicle is still for 1.5 s).
    first = slice(0, 50)
    assert tilt_err_deg(q[first], truth[first]).max() < 2.0
    assert heading_err_deg(q[first], truth[first]).max() < 3.0
    return rows


# ----------------------------------------------------------------------------- behaviour

def test_subprocess_200hz_conditioned_matches_truth(tmp_path):
    t, truth, gyro, accel, mag = make_log(seed=1)
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    proc = subprocess.run([sys.executable, "-m", "firmware_sim.replay", "--csv", str(src),
                           "--observer", "conditioned", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows = check_against_truth(out, t, truth)
    bound = 0.02 + (1 / 32 + 0.5 / 32) / 32  # property 5 of the conditioned observer
    assert np.linalg.norm(rows[:, 5:8], axis=1).max() <= bound


@pytest.mark.parametrize("kind", ["conditioned", "standard"])
def test_jittered_timestamps_both_observers(tmp_path, kind):
    t, truth, gyro, accel, mag = make_log(seed=2, rate_hz=150.0, jitter=0.4)
    assert np.ptp(np.diff(t)) > 0.5 / 150.0  # really irregular
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    assert call(["--csv", src, "--observer", kind, "--out", out]) == 0
    check_against_truth(out, t, truth)


def test_bias_estimate_converges_toward_true_bias(tmp_path):
    bias = np.array([0.006, -0.008, 0.005])
    t, truth, gyro, accel, mag = make_log(seconds=60.0, rate_hz=100.0, seed=3, bias=bias)
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    assert call(["--csv", src, "--observer", "standard", "--out", out]) == 0
    _, rows = read_output(out)
    assert np.all(rows[0, 5:8] == 0.0)
    b_end = rows[t >= t[-1] - 5.0, 5:8].mean(axis=0)
    assert np.linalg.norm(b_end - bias) < 0.3 * np.linalg.norm(bias)


def test_mag_ref_auto_in_milligauss_recovers_dip_and_magnetic_heading(tmp_path):
    t, truth, gyro, accel, mag = make_log(seed=4, mag_scale=1000.0)
    # Oracle for the derived reference, straight from m_I.
    log = rp.ImuLog(t, gyro, accel, mag)
    ref = rp.auto_mag_ref(log)
    dip = math.degrees(math.atan2(ref[2], math.hypot(ref[0], ref[1])))
    assert abs(dip - TRUE_DIP_DEG) < 1.0
    assert ref[1] == 0.0 and ref[0] > 0.0
    assert np.linalg.norm(ref) == pytest.approx(1000.0 * np.linalg.norm(M_I), rel=0.01)

    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    assert call(["--csv", src, "--mag-ref", "auto", "--out", out]) == 0
    # Heading is now from magnetic north: truth turned by minus the declination.
    magnetic = Rotation.from_euler("z", -TRUE_DECLINATION_DEG, degrees=True) * truth
    check_against_truth(out, t, magnetic, heading_deg=2.0)
    _, rows = read_output(out)
    late = t >= t[0] + 10.0
    true_north_err = heading_err_deg(rows[late, 1:5], truth[late])
    assert np.all(np.abs(true_north_err - abs(TRUE_DECLINATION_DEG)) < 1.5)


def test_explicit_mag_ref_in_milligauss(tmp_path):
    t, truth, gyro, accel, mag = make_log(seed=5, mag_scale=1000.0)
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    ref = ",".join(repr(v) for v in (1000.0 * M_I).tolist())
    assert call(["--csv", src, f"--mag-ref={ref}", "--observer", "standard", "--out", out]) == 0
    check_against_truth(out, t, truth)


def test_initial_attitude_triad_against_truth():
    for seed, euler in enumerate([(0, 0, 0), (30, -20, -170), (-45, 10, 60)]):
        t, truth, gyro, accel, mag = make_log(seconds=1.2, seed=10 + seed, q0_euler_deg=euler)
        q0 = rp.initial_attitude(rp.ImuLog(t, gyro, accel, mag), M_I)
        assert tilt_err_deg(q0[None], truth[:1])[0] < 0.5
        assert heading_err_deg(q0[None], truth[:1])[0] < 1.0


def test_column_order_and_extra_columns_do_not_matter(tmp_path):
    t, truth, gyro, accel, mag = make_log(seconds=4.0, seed=6)
    plain, shuffled = tmp_path / "a.csv", tmp_path / "b.csv"
    write_csv(plain, t, gyro, accel, mag)
    cols = dict(zip(HEADER.split(","), np.column_stack([t, gyro, accel, mag]).T.tolist()))
    order = ["mz", "note", "ax", "t_s", "gy", "my", "gx", "az", "mx", "temp_c", "gz", "ay"]
    lines = [" , ".join(order)]
    for k in range(len(t)):
        lines.append(",".join("ok" if c == "note" else "21.5" if c == "temp_c" else repr(cols[c][k])
                              for c in order))
    shuffled.write_text("\r\n".join(lines) + "\r\n")  # CRLF and padded header too
    assert call(["--csv", plain, "--out", tmp_path / "a_out.csv"]) == 0
    assert call(["--csv", shuffled, "--out", tmp_path / "b_out.csv"]) == 0
    assert (tmp_path / "a_out.csv").read_bytes() == (tmp_path / "b_out.csv").read_bytes()


def test_replaces_existing_output(tmp_path):
    t, truth, gyro, accel, mag = make_log(seconds=2.0, seed=7)
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    out.write_text("old\n")
    assert call(["--csv", src, "--out", out]) == 0
    assert read_output(out)[1].shape == (len(t), 8)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["att.csv", "imu.csv"]


# ----------------------------------------------------------------------------- bad input

def _valid_lines(n=30):
    t, truth, gyro, accel, mag = make_log(seconds=n / 200.0, seed=8)
    data = np.column_stack([t, gyro, accel, mag])
    return [HEADER] + [",".join(repr(v) for v in row) for row in data.tolist()]


def _edit(line_no, fn):
    """Apply ``fn`` to 1-based line ``line_no`` of the valid file."""
    def make():
        lines = _valid_lines()
        lines[line_no - 1] = fn(lines[line_no - 1])
        return ("\n".join(lines) + "\n").encode()
    return make


def _set_field(col, value):
    i = HEADER.split(",").index(col)
    return lambda ln: ",".join(value if j == i else f for j, f in enumerate(ln.split(",")))


def _bad_byte(line_no):
    lines = [ln.encode() for ln in _valid_lines()]
    lines[line_no - 1] = lines[line_no - 1][:5] + b"\xff" + lines[line_no - 1][5:]
    return b"\n".join(lines) + b"\n"


def _time_of(line_no):
    return _valid_lines()[line_no - 1].split(",")[0]


BAD = {
    "missing column": (lambda: ("\n".join(ln.rsplit(",", 1)[0] for ln in _valid_lines())
                                + "\n").encode(), 1, "mz"),
    "duplicate column": (_edit(1, lambda ln: ln.replace("gy", "gx")), 1, "gx"),
    "non-numeric": (_edit(17, _set_field("ay", "0.1x")), 17, "not a number"),
    "empty field": (_edit(12, _set_field("gz", "")), 12, "not a number"),
    "nan": (_edit(9, _set_field("mx", "nan")), 9, "finite"),
    "inf": (_edit(23, _set_field("t_s", "inf")), 23, "finite"),
    "time backwards": (_edit(17, _set_field("t_s", _time_of(15))), 17, "time goes backwards"),
    "time repeated": (_edit(6, _set_field("t_s", _time_of(5))), 6, "does not increase"),
    "empty file": (lambda: b"", 1, "empty"),
    "header only": (lambda: (HEADER + "\n").encode(), 1, "no data"),
    "too few fields": (_edit(5, lambda ln: ln.rsplit(",", 1)[0]), 5, "fields"),
    "too many fields": (_edit(28, lambda ln: ln + ",1.0"), 28, "fields"),
    "blank line inside": (_edit(10, lambda ln: ""), 10, "blank"),
    "not utf-8": (lambda: _bad_byte(15), 15, "UTF-8"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("existing", [False, True])
def test_malformed_input_exits_2_and_writes_nothing(tmp_path, capsys, case, existing):
    make, line, phrase = BAD[case]
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    src.write_bytes(make())
    before = b"precious,1\n2,3\n"
    if existing:
        out.write_bytes(before)
    assert call(["--csv", src, "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"replay-imu: {src} line {line}: "), err
    assert phrase.lower() in err.lower(), err
    if existing:
        assert out.read_bytes() == before
    else:
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["imu.csv"] + (["att.csv"] if existing else []))


def test_time_backwards_message_shows_both_times(tmp_path, capsys):
    lines = ["t_s,gx,gy,gz,ax,ay,az,mx,my,mz"]
    lines += [f"{12.30 + 0.01 * k:.2f},0,0,0,0,0,-9.81,0.15,0,0.5" for k in range(6)]
    lines.insert(7, "12.34,0,0,0,0,0,-9.81,0.15,0,0.5")  # line 8, after 12.35 on line 7
    src = tmp_path / "imu.csv"
    src.write_text("\n".join(lines) + "\n")
    assert call(["--csv", src, "--out", tmp_path / "o.csv"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"replay-imu: {src} line 8: time goes backwards (12.34 after 12.35)")


def test_output_equal_to_input_is_refused(tmp_path, capsys):
    src = tmp_path / "imu.csv"
    src.write_text("\n".join(_valid_lines()) + "\n")
    before = src.read_bytes()
    assert call(["--csv", src, "--out", tmp_path / "." / "imu.csv"]) == 2
    assert "input file" in capsys.readouterr().err
    assert src.read_bytes() == before


@pytest.mark.parametrize("where", ["missing dir", "parent is a file", "out is a dir"])
def test_unusable_output_path(tmp_path, capsys, where):
    src = tmp_path / "imu.csv"
    src.write_text("\n".join(_valid_lines()) + "\n")
    out = {"missing dir": tmp_path / "nope" / "o.csv", "parent is a file": src / "o.csv",
           "out is a dir": tmp_path}[where]
    assert call(["--csv", src, "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("replay-imu: --out") and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["imu.csv"]


def test_missing_input_file(tmp_path, capsys):
    assert call(["--csv", tmp_path / "none.csv", "--out", tmp_path / "o.csv"]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("text", ["1,2", "a,b,c", "1,2,nan", "0,0,0.5", "1,2,3,4"])
def test_bad_mag_ref_is_a_usage_error(tmp_path, text):
    src = tmp_path / "imu.csv"
    src.write_text("\n".join(_valid_lines()) + "\n")
    with pytest.raises(SystemExit) as exc:
        call(["--csv", src, f"--mag-ref={text}", "--out", tmp_path / "o.csv"])
    assert exc.value.code == 2
    assert not (tmp_path / "o.csv").exists()


def test_auto_mag_ref_needs_a_heading(tmp_path, capsys):
    lines = [HEADER] + [f"{0.01 * k!r},0,0,0,0,0,-9.81,0,0,0.5" for k in range(50)]
    src = tmp_path / "imu.csv"
    src.write_text("\n".join(lines) + "\n")
    assert call(["--csv", src, "--mag-ref", "auto", "--out", tmp_path / "o.csv"]) == 2
    assert "parallel to gravity" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()


# ----------------------------------------------------------------------------- truth in, errors out

def write_csv_with_truth(path, t, gyro, accel, mag, truth_q, blank=()):
    header = HEADER + ",qw,qx,qy,qz"
    lines = [header]
    for k, row in enumerate(np.column_stack([t, gyro, accel, mag, truth_q]).tolist()):
        fields = [repr(v) for v in row]
        if k in blank:
            fields[-4:] = [""] * 4
        lines.append(",".join(fields))
    Path(path).write_text("\n".join(lines) + "\n")


def test_attitude_errors_against_scipy():
    """Estimate = Rz(off) * Rh(e(t)) * truth with a known horizontal-axis error and a
    known heading wobble: the split gives back the tilt angle, the wobble and the offset."""
    rng = np.random.default_rng(21)
    n = 500
    truth = Rotation.from_euler("ZYX", rng.uniform(-60, 60, (n, 3)), degrees=True)
    tilt = np.radians(rng.uniform(0, 5, n))
    axis_az = rng.uniform(0, 2 * np.pi, n)
    horiz = Rotation.from_rotvec(tilt[:, None] * np.stack([np.cos(axis_az), np.sin(axis_az), 0 * tilt], 1))
    wobble = np.radians(3.0 * np.sin(np.linspace(0, 6 * np.pi, n)))
    off = np.radians(-137.0)
    est = Rotation.from_euler("z", (off + wobble)[:, None]) * horiz * truth
    err = rp.attitude_errors(np.arange(n) * 0.01, est.as_quat(scalar_first=True),
                             truth.as_quat(scalar_first=True))
    np.testing.assert_allclose(err.inclination_deg, np.degrees(tilt), atol=1e-9)
    assert abs(err.heading_offset_deg - (-137.0)) < 0.05  # the wobble's circular mean is ~0
    np.testing.assert_allclose(err.heading_deg, np.degrees(wobble) - (err.heading_offset_deg + 137.0),
                               atol=1e-9)
    corrected = Rotation.from_euler("z", -np.radians(err.heading_offset_deg)) * est * truth.inv()
    np.testing.assert_allclose(err.total_deg, np.degrees(corrected.magnitude()), atol=1e-9)


def test_replay_with_truth_reports_rmse_errors_and_plot(tmp_path, capsys):
    t, truth, gyro, accel, mag = make_log(seconds=12.0, seed=22)
    # the truth in a frame turned 40 deg about the vertical (a mocap room): the offset is removed
    room = Rotation.from_euler("z", 40, degrees=True)
    src = tmp_path / "imu.csv"
    write_csv_with_truth(src, t, gyro, accel, mag, (room * truth).as_quat(scalar_first=True), blank={5, 6})
    out, errs, png = tmp_path / "att.csv", tmp_path / "err.csv", tmp_path / "err.png"
    assert call(["--csv", src, "--out", out, "--errors", errs, "--plot", png, "--observer", "robust"]) == 0
    said = capsys.readouterr().out
    import re
    offset = float(re.search(r"heading offset (-?[0-9.]+) deg removed", said).group(1))
    assert abs(offset - (-40.0)) < 1.5
    rows = np.genfromtxt(errs, delimiter=",", skip_header=1)
    assert np.isnan(rows[5:7, 1:]).all() and not np.isnan(rows[7:, 1:]).any()
    assert np.nanmax(rows[len(rows) // 2:, 3]) < 1.0      # inclination
    assert np.nanmax(rows[len(rows) // 2:, 1]) < 3.0      # total, the 40 deg offset removed
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_table_over_trials(tmp_path, capsys):
    paths = []
    for seed in (23, 24):
        t, truth, gyro, accel, mag = make_log(seconds=8.0, seed=seed)
        p = tmp_path / f"trial{seed}.csv"
        write_csv_with_truth(p, t, gyro, accel, mag, truth.as_quat(scalar_first=True))
        paths += ["--csv", p]
    table = tmp_path / "table.md"
    assert call(["--bench", "all", *paths, "--out", table, "--plot-dir", tmp_path]) == 0
    text = table.read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"
    assert "| trial23 |" in text and "| trial24 |" in text and "**mean of 2**" in text
    assert "| conditioned | standard | robust | vqf |" in text
    assert (tmp_path / "trial23.png").exists()


@pytest.mark.parametrize("kind", ["robust", "vqf"])
def test_new_observers_through_replay_match_truth(tmp_path, kind):
    t, truth, gyro, accel, mag = make_log(seed=25)
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    write_csv(src, t, gyro, accel, mag)
    assert call(["--csv", src, "--out", out, "--observer", kind]) == 0
    check_against_truth(out, t, truth, tilt_deg=1.5, heading_deg=4.0)


def test_gzip_input(tmp_path):
    import gzip
    t, truth, gyro, accel, mag = make_log(seconds=3.0, seed=26)
    plain = tmp_path / "a.csv"
    write_csv(plain, t, gyro, accel, mag)
    packed = tmp_path / "a.csv.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    assert call(["--csv", plain, "--out", tmp_path / "o1.csv"]) == 0
    assert call(["--csv", packed, "--out", tmp_path / "o2.csv"]) == 0
    assert (tmp_path / "o1.csv").read_bytes() == (tmp_path / "o2.csv").read_bytes()
    (tmp_path / "bad.csv.gz").write_bytes(b"not gzip at all")
    assert call(["--csv", tmp_path / "bad.csv.gz", "--out", tmp_path / "o3.csv"]) == 2


def _truth_lines(edit_line, fn):
    t, truth, gyro, accel, mag = make_log(seconds=0.1, seed=27)
    q = truth.as_quat(scalar_first=True)
    lines = [HEADER + ",qw,qx,qy,qz"] + [",".join(repr(v) for v in row)
                                         for row in np.column_stack([t, gyro, accel, mag, q]).tolist()]
    lines[edit_line - 1] = fn(lines[edit_line - 1])
    return "\n".join(lines) + "\n"


def _truth_field(col, value):
    i = (HEADER + ",qw,qx,qy,qz").split(",").index(col)
    return lambda ln: ",".join(value if j == i else f for j, f in enumerate(ln.split(",")))


BAD_TRUTH = {
    "partial truth header": (lambda: _truth_lines(1, lambda ln: ln.replace(",qz", ",zz")), 1, "qz"),
    "one truth field empty": (lambda: _truth_lines(7, _truth_field("qx", "")), 7, "empty while"),
    "truth not a number": (lambda: _truth_lines(4, _truth_field("qw", "one")), 4, "not a number"),
    "truth nan": (lambda: _truth_lines(9, _truth_field("qy", "nan")), 9, "finite"),
    "truth not unit": (lambda: _truth_lines(11, _truth_field("qw", "3.0")), 11, "norm"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRUTH))
def test_bad_truth_names_the_line(tmp_path, capsys, case):
    make, line, phrase = BAD_TRUTH[case]
    src, out = tmp_path / "imu.csv", tmp_path / "att.csv"
    src.write_text(make())
    assert call(["--csv", src, "--out", out]) == 2
    err = capsys.readouterr().err
    assert f"line {line}:" in err and phrase in err
    assert not out.exists()


def test_bench_needs_truth_and_known_kinds(tmp_path, capsys):
    t, truth, gyro, accel, mag = make_log(seconds=2.0, seed=28)
    src = tmp_path / "imu.csv"
    write_csv(src, t, gyro, accel, mag)
    assert call(["--bench", "robust", "--csv", src]) == 2
    assert "needs the truth" in capsys.readouterr().err
    assert call(["--bench", "robust,kalman", "--csv", src]) == 2
    assert "kalman" in capsys.readouterr().err
    assert call(["--csv", src, "--csv", src, "--out", tmp_path / "o.csv"]) == 2
    assert "only --bench" in capsys.readouterr().err
