"""The simulated chips of the APM 2.5: truth in, raw datasheet-unit samples out.

One model per file, each taking its parameters (``config.py``, loaded from
``configs/sensors.toml``) and a seeded ``numpy.random.Generator``:

* :class:`Imu` (MPU6000 gyro + accelerometer, DLPF, rotor vibration),
* :class:`Magnetometer` (HMC5883L with hard/soft iron, motor-current field),
* :class:`Sonar` (Maxbotix EZ0),
* :class:`RcReceiver` (PPM stick input).
"""
from .config import ImuConfig, MagConfig, RcConfig, SensorsConfig, SonarConfig
from .imu import Imu
from .magnetometer import Magnetometer
from .rc import RcReceiver
from .sonar import Sonar

__all__ = ["Imu", "ImuConfig", "MagConfig", "Magnetometer", "RcConfig", "RcReceiver",
           "SensorsConfig", "Sonar", "SonarConfig"]
