"""``groundstation calibrate mag`` on a real magnetometer turned through all orientations.

``tests/data/ck_explorer_mag`` (provenance and licence in its README): 2000 readings
of a real IMU's raw magnetometer with its accelerometer, turned about every axis.
What a good fit must do, judged here without the tool's own numbers:

* the field's magnitude is the same in every orientation, so the spread of |m|
  after the correction (3.2), computed here from the parameters the tool wrote,
  must shrink from ~32 % of the mean to under 1.8 % (a hard-iron-only fit of
  these readings leaves 2.6 %, so a fit that ignores the soft iron fails);
* the angle between the field and gravity (the accelerometer, another sensor)
  is the same in every orientation too: its spread over the near-static
  readings must shrink from ~31 degrees to under 4;
* a textbook algebraic ellipsoid fit written here (general quadric by least
  squares, corrected by its matrix square root) leaves a spread the tool's fit
  must match or beat.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import sqrtm

from flightmath.magnetometer_model import soft_iron_matrix
from groundstation import cli
from groundstation.calibrate import mag_csv

LOG = Path(__file__).resolve().parent.parent / "data" / "ck_explorer_mag" / "acc_mag_log_every6th.csv"
FIELD_GAUSS = 0.309        # the readings' own sphere radius (README); the spreads are scale-free


def columns():
    data = np.genfromtxt(LOG, delimiter=",", names=True)
    acc = np.column_stack([data["ax"], data["ay"], data["az"]])
    raw = np.column_stack([data["mx"], data["my"], data["mz"]])
    return acc, raw


def spread(m) -> tuple[float, float]:
    """std/mean of |m|, and max - min of |m|."""
    n = np.linalg.norm(m, axis=1)
    return float(n.std() / n.mean()), float(n.max() - n.min())


def dip_spread_deg(m, acc) -> float:
    """Spread (std) of the angle between field and specific force over near-static readings."""
    still = np.abs(np.linalg.norm(acc, axis=1) - 1.0) < 0.02
    cos = np.sum(m * acc, axis=1) / np.linalg.norm(m, axis=1) / np.linalg.norm(acc, axis=1)
    return float(np.degrees(np.arccos(np.clip(cos[still], -1, 1))).std())


def algebraic_ellipsoid_correction(m) -> np.ndarray:
    """The textbook fit: x^T A x + 2 g^T x = 1 by least squares; centre c = -A^-1 g;
    corrected readings sqrtm(A / (1 + c^T A c)) (m - c) lie on the unit sphere."""
    x, y, z = m.T
    d = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z])
    v, *_ = np.linalg.lstsq(d, np.ones(len(m)), rcond=None)
    a = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    c = -np.linalg.solve(a, v[6:9])
    w = np.real(sqrtm(a / (1.0 + c @ a @ c)))
    return (m - c) @ w.T


def run_cli(tmp_path, capsys, *extra) -> tuple[np.ndarray, np.ndarray, str]:
    """The tool's K_m and xi, read back from the firmware config it writes."""
    out = tmp_path / "fw.toml"
    assert cli.main(["calibrate", "mag", "--csv", str(LOG), "--field-gauss", str(FIELD_GAUSS),
                     "--out", str(out), *extra]) == 0
    cal = tomllib.loads(out.read_text())["mag_calibration"]
    k = soft_iron_matrix(cal["scale"], cal["misalignment_rad"])        # (3.1)'s K_m
    return k, np.asarray(cal["offset_gauss"], float), capsys.readouterr().out


def correct(raw, k, xi) -> np.ndarray:
    return np.linalg.solve(k, (raw - xi).T).T                          # (3.2)


def test_the_log_is_read_by_its_column_names():
    acc, raw = columns()
    np.testing.assert_array_equal(mag_csv.read_samples(LOG), raw)
    assert len(raw) == 2000


def test_the_fit_makes_a_real_field_constant(tmp_path, capsys):
    acc, raw = columns()
    k, xi, printed = run_cli(tmp_path, capsys)
    after = correct(raw, k, xi)
    k_h, xi_h, _ = run_cli(tmp_path, capsys, "--hard-iron")
    hard = correct(raw, k_h, xi_h)
    textbook = algebraic_ellipsoid_correction(raw)
    rows = {"raw": raw, "tool (3.1)": after, "tool --hard-iron": hard, "textbook": textbook}
    for name, m in rows.items():
        rel, rng = spread(m)
        unit = FIELD_GAUSS if name == "textbook" else 1.0                # its sphere is unit
        print(f"{name:17s} |m| std/mean {100 * rel:6.2f} %  max-min {rng * unit * 1000:6.1f} mG"
              f"  dip spread {dip_spread_deg(m, acc):5.2f} deg")
    rel_raw, rng_raw = spread(raw)
    rel, rng = spread(after)
    assert rel_raw > 0.3 and rng_raw > 0.6                  # what the tool is given
    assert rel < 0.018 and rng < 0.04                       # a hard-iron-only fit fails both
    assert spread(hard)[0] > 0.018                          # ... as shown here
    assert rel <= 1.02 * spread(textbook)[0]
    assert dip_spread_deg(raw, acc) > 25 and dip_spread_deg(after, acc) < 4
    # The spread the tool prints is the one computed here from what it wrote.
    n = np.linalg.norm(after, axis=1)
    assert f"{np.std(np.linalg.norm(raw, axis=1)) * 1000:.1f} mG before, " \
           f"{n.std() * 1000:.1f} mG after" in printed


@pytest.mark.parametrize("keep", [slice(0, 700), slice(0, 2000, 3)])
def test_too_few_real_readings_are_refused(tmp_path, capsys, keep):
    """Part of the same log: fewer than 1000 readings is an error that writes nothing."""
    path = tmp_path / "part.csv"
    lines = LOG.read_text().splitlines()
    path.write_text("\n".join([lines[0]] + lines[1:][keep]) + "\n")
    out = tmp_path / "fw.toml"
    assert cli.main(["calibrate", "mag", "--csv", str(path), "--field-gauss", str(FIELD_GAUSS),
                     "--out", str(out)]) == 2
    assert "too few samples" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("body, why", [
    ("ax,mx,my,mz,mx\n1,2,3,4,5\n", r"line 1: a column name is repeated"),
    ("ax,ay,az,mx,my,mz\n1,2,3,4,5,6\n1,2,3,4,5\n", r"line 3: expected 6 columns \(as the header\)"),
    ("# logged by hand\nax,mx,my,mz\n1,2,x,4\n", r"line 3: not a number"),
])
def test_a_named_column_log_is_read_strictly(tmp_path, body, why):
    path = tmp_path / "log.csv"
    path.write_text(body)
    with pytest.raises(mag_csv.SampleFileError, match=why):
        mag_csv.read_samples(path)
    path.write_text("# comment first\nmz,ay,mx,my\n3,9,1,2\n")     # columns found by name
    np.testing.assert_array_equal(mag_csv.read_samples(path), [[1.0, 2.0, 3.0]])
