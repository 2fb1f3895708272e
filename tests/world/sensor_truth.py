"""TruthBlock fixtures for the sensor tests: one 10 ms tick of 1 kHz rows."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from firmware_sim.world.sensors import SensorsConfig
from firmware_sim.world.truth import TruthBlock
from flightmath.params import load

ROWS = 10
RATE_HZ = 1000.0
G = 9.81
CONFIG_PATH = Path(__file__).resolve().parents[2] / "configs" / "sensors.toml"


def default_config() -> SensorsConfig:
    return load(CONFIG_PATH, SensorsConfig)


def with_(table, **changes):
    """A copy of a frozen config table with some fields changed (re-validated)."""
    return dataclasses.replace(table, **changes)


def truth_block(tick: int, *, rotor_rad_s=0.0, q=(1.0, 0.0, 0.0, 0.0), omega_rad_s=(0.0, 0.0, 0.0),
                specific_force_m_s2=(0.0, 0.0, -G), range_m=1.0) -> TruthBlock:
    """Tick ``tick`` of a constant state: rows at t = (10 tick + 1 .. 10 tick + 10) ms."""
    t_s = (tick * ROWS + np.arange(1, ROWS + 1)) / RATE_HZ
    rows = lambda v: np.tile(np.asarray(v, dtype=float), (ROWS, 1))  # noqa: E731
    rotor = np.broadcast_to(np.asarray(rotor_rad_s, dtype=float), (4,))
    return TruthBlock(t_s=t_s, position_ned_m=rows((0.0, 0.0, -1.0)),
                      velocity_ned_m_s=rows((0.0, 0.0, 0.0)), q=rows(q),
                      omega_body_rad_s=rows(omega_rad_s),
                      specific_force_body_m_s2=rows(specific_force_m_s2),
                      rotor_omega_rad_s=rows(rotor), range_down_m=np.full(ROWS, float(range_m)))


def run_ticks(model_sample, n_ticks: int, first_tick: int = 0, **state) -> list:
    """Call ``model_sample`` on consecutive ticks; collect every non-None output."""
    out = []
    for k in range(first_tick, first_tick + n_ticks):
        got = model_sample(truth_block(k, **state))
        if isinstance(got, list):
            out.extend(got)
        elif got is not None:
            out.append(got)
    return out
