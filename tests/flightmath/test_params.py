"""Strict config loading: each kind of bad value is refused with file, key and expectation."""
import shutil
from pathlib import Path

import pytest

from firmware_sim import configs
from firmware_sim.firmware.attitude import THESIS_FLIGHT_GAINS, AttitudeGains
from flightmath.params import ConfigError, load
from flightmath.vehicle import Vehicle

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_shipped_configs_load_with_thesis_values():
    v = configs.load_vehicle()
    assert v.mass_kg == 1.23 and v.airframe.arm_length_m == 0.27
    assert v.rotors.thrust_coeff == 9.408e-6 and v.rotors.torque_coeff == 3.76e-7
    fw = configs.load_firmware()
    # The thesis's flight gains (4.11) lack margin on the assumed inertia: the defaults are
    # chosen in test_attitude_margin.py; they must be what the shipped file holds.
    assert fw.attitude == AttitudeGains()
    assert THESIS_FLIGHT_GAINS.gamma_n_m_s == (0.8, 0.8, 0.1) and THESIS_FLIGHT_GAINS.alpha_n_m == 4.2
    assert fw.observer.conditioned.k3 == fw.observer.conditioned.k1 / 32
    configs.load_sensors()
    configs.load_world()


def _write(tmp_path, text: str) -> Path:
    src = (CONFIGS / "vehicle.toml").read_text()
    path = tmp_path / "vehicle.toml"
    path.write_text(text(src) if callable(text) else text)
    return path


@pytest.mark.parametrize("edit, key, words", [
    (lambda s: s.replace("mass_kg = 1.23", "mass_kg = 1.23\nmass_kgg = 2"), "airframe.mass_kgg",
     "unknown key"),
    (lambda s: s.replace("mass_kg = 1.23", ""), "airframe.mass_kg", "missing"),
    (lambda s: s.replace("mass_kg = 1.23", 'mass_kg = "1.23"'), "airframe.mass_kg", "expected a number"),
    (lambda s: s.replace("mass_kg = 1.23", "mass_kg = true"), "airframe.mass_kg", "expected a number"),
    (lambda s: s.replace("mass_kg = 1.23", "mass_kg = -1.0"), "airframe.mass_kg", "out of range"),
    (lambda s: s.replace("mass_kg = 1.23", "mass_kg = nan"), "airframe.mass_kg", "finite"),
    (lambda s: s.replace("pwm_min_us = 1100", "pwm_min_us = 1100.5"), "rotors.pwm_min_us",
     "expected an integer"),
    (lambda s: s.replace("inertia_kg_m2 = [0.0135, 0.0135, 0.024]", "inertia_kg_m2 = [0.0135, 0.0135]"),
     "airframe.inertia_kg_m2", "3 values"),
    (lambda s: s.replace("inertia_kg_m2 = [0.0135, 0.0135, 0.024]", "inertia_kg_m2 = [0.0135, 0, 0.024]"),
     "airframe.inertia_kg_m2[1]", "out of range"),
    (lambda s: s.replace("omega_max_rad_s = 988.0", "omega_max_rad_s = 300.0"), "rotors.omega_max_rad_s",
     "cannot lift"),
    (lambda s: s.replace("[rotors]", "[rotor]"), "rotor", "unknown key"),
])
def test_bad_values_name_file_key_and_expectation(tmp_path, edit, key, words):
    path = _write(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load(path, Vehicle)
    err = info.value
    assert err.key == key
    assert str(path) in str(err) and key in str(err)
    assert words in str(err)


def test_syntax_error_and_missing_file(tmp_path):
    path = _write(tmp_path, "mass_kg = = 3")
    with pytest.raises(ConfigError, match="vehicle.toml: <syntax>"):
        load(path, Vehicle)
    with pytest.raises(ConfigError, match="file not found"):
        load(tmp_path / "nope.toml", Vehicle)


def test_choices_and_cross_field_checks(tmp_path):
    fw = tmp_path / "firmware.toml"
    shutil.copy(CONFIGS / "firmware.toml", fw)
    text = fw.read_text()
    fw.write_text(text.replace('kind = "conditioned"', 'kind = "kalman"'))
    with pytest.raises(ConfigError, match=r"observer.kind: expected one of 'conditioned', 'standard'"):
        configs.load_firmware(fw)
    fw.write_text(text.replace("mag_rate_hz = 50", "mag_rate_hz = 30"))
    with pytest.raises(ConfigError, match="mag_rate_hz: must divide loop_rate_hz"):
        configs.load_firmware(fw)
    fw.write_text(text.replace("centre_us = [1500, 1500, 1500, 1500]", "centre_us = [1500, 1950, 1500, 1500]"))
    with pytest.raises(ConfigError, match=r"rc.centre_us\[1\]"):
        configs.load_firmware(fw)
