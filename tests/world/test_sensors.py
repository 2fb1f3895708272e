"""All sensor models together: the shipped config loads, rates from consecutive ticks."""
import numpy as np
import pytest

from firmware_sim.world.sensors import Imu, Magnetometer, Sonar, SensorsConfig
from flightmath.params import ConfigError, from_dict, load, to_dict

from .sensor_truth import CONFIG_PATH, default_config, truth_block


def test_shipped_config_loads_with_thesis_values():
    cfg = load(CONFIG_PATH, SensorsConfig)
    assert cfg.imu.dlpf_gyro_hz == 42.0 and cfg.imu.internal_rate_hz / cfg.imu.output_divider == 200
    assert cfg.mag.scale_e == (0.7755, 0.7583, 0.6833)            # Table 3.3
    assert cfg.mag.misalignment_rho_rad == (-0.0421, 0.0078, -0.0464)
    assert cfg.mag.offset_xi_gauss == (0.0952, 0.0045, 0.0854)
    assert cfg.rc.min_us[2] == 1100 and cfg.rc.max_us[2] == 1900  # 3.2.1


def test_bad_values_are_refused_with_their_key():
    data = to_dict(default_config())
    data["imu"]["mount"] = "rubber"
    with pytest.raises(ConfigError, match="imu.mount"):
        from_dict(data, SensorsConfig)
    data = to_dict(default_config())
    data["imu"]["dlpf_gyro_hz"] = 600.0
    with pytest.raises(ConfigError, match="imu.dlpf_gyro_hz"):
        from_dict(data, SensorsConfig)
    data = to_dict(default_config())
    data["rc"]["centre_us"][1] = 1000
    with pytest.raises(ConfigError, match=r"rc.centre_us\[1\]"):
        from_dict(data, SensorsConfig)


def test_rates_over_one_second_of_ticks():
    cfg = default_config()
    rng = np.random.default_rng(0)
    imu, mag, sonar = Imu(cfg.imu, rng), Magnetometer(cfg.mag, rng), Sonar(cfg.sonar, rng)
    counts = {"imu": 0, "mag": 0, "sonar": 0}
    for k in range(100):
        block = truth_block(k, rotor_rad_s=566.0)
        counts["imu"] += len(imu.sample(block))
        counts["mag"] += mag.sample(block) is not None
        counts["sonar"] += sonar.sample(block) is not None
    assert counts["imu"] == 200 and counts["mag"] == 50 and 20 <= counts["sonar"] <= 21
