"""Where the emulator finds its TOML files, and one loader per schema."""
from __future__ import annotations

from pathlib import Path

import flowland_configs
from flightmath.params import load
from flightmath.vehicle import Vehicle

from .firmware.config import FirmwareParams
from .world.sensors.config import SensorsConfig
from .world.world import WorldParams

# The built-in files (configs/ in a checkout, flowland_configs when installed).
DEFAULT_DIR = flowland_configs.DIR


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    return load(path or DEFAULT_DIR / "vehicle.toml", Vehicle)


def load_firmware(path: str | Path | None = None) -> FirmwareParams:
    return load(path or DEFAULT_DIR / "firmware.toml", FirmwareParams)


def load_sensors(path: str | Path | None = None) -> SensorsConfig:
    return load(path or DEFAULT_DIR / "sensors.toml", SensorsConfig)


def load_world(path: str | Path | None = None) -> WorldParams:
    return load(path or DEFAULT_DIR / "world.toml", WorldParams)
