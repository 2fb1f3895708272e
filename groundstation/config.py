"""The ground station's own configuration file (``groundstation run --config FILE``).

One TOML file with two optional tables, each loaded by the strict loader
(:mod:`flightmath.params`), so a typo is an error naming the file and the
dotted key (``mission.hover_sx``) instead of a silent default:

* ``[mission]``  :class:`groundstation.mission.MissionParams`;
* ``[gains]``    :class:`groundstation.control.flow_control.FlowGains`.

A missing table (or key) takes the schema's default; ``configs/groundstation.toml``
writes every default out, with its unit.  The camera and the vehicle have
files of their own (``configs/camera.toml``, ``configs/vehicle.toml``): the
same files the emulator reads, so SITL and hardware fly the same numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import flowland_configs
from flightmath.params import load

from .control.flow_control import FlowGains
from .mission import MissionParams

CONFIGS = flowland_configs.DIR
DEFAULT_CONFIG = CONFIGS / "groundstation.toml"


@dataclass(frozen=True)
class GroundStationConfig:
    """The file's schema: the loader treats each dataclass field as one table."""
    mission: MissionParams = field(default_factory=MissionParams)
    gains: FlowGains = field(default_factory=FlowGains)


def load_groundstation_config(path: str | Path = DEFAULT_CONFIG) -> tuple[MissionParams, FlowGains]:
    """Read ``path``; :class:`flightmath.params.ConfigError` (a ValueError) names file and key."""
    cfg = load(path, GroundStationConfig)
    return cfg.mission, cfg.gains
