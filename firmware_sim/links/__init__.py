"""Emulated links between the firmware emulator and the ground station."""
from .radio import RadioLink, RadioParams

__all__ = ["RadioLink", "RadioParams"]
