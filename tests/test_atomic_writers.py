"""The three writers built on flightmath.atomic_file keep their own error behaviour.

replay-imu words a ReplayError by stage, the firmware's EEPROM writer thread
records the OSError text and keeps flying, the calibration tools let an OSError
through (their command line prints it); none leaves a temporary behind.
"""
from __future__ import annotations

import errno
import os

import pytest

from flightmath import atomic_file


def _full_disk(monkeypatch):
    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(atomic_file.os, "fsync", fsync)


def test_replay_write_atomic_says_create_or_write(tmp_path, monkeypatch):
    from firmware_sim.replay import ReplayError, write_atomic
    missing = tmp_path / "nope" / "o.csv"
    with pytest.raises(ReplayError, match=r"^--out .*o\.csv: cannot create a file in .*nope.* "
                                          r"\(No such file or directory\)$"):
        write_atomic(missing, "x\n")
    out = tmp_path / "o.csv"
    out.write_text("before\n")
    _full_disk(monkeypatch)
    with pytest.raises(ReplayError, match=r"^--out .*o\.csv: write failed \(No space left on device\)$"):
        write_atomic(out, "after\n")
    assert out.read_text() == "before\n" and sorted(p.name for p in tmp_path.iterdir()) == ["o.csv"]


def test_eeprom_writer_records_the_error_and_a_later_write_succeeds(tmp_path, monkeypatch):
    from firmware_sim import configs
    from firmware_sim.firmware.param_table import EepromWriter, parse_eeprom
    params = configs.load_firmware()
    path = tmp_path / "eeprom.txt"
    writer = EepromWriter(path)
    real_fsync = atomic_file.os.fsync
    _full_disk(monkeypatch)
    writer.submit(params)
    assert writer.flush()
    assert writer.errors and "No space left on device" in writer.errors[-1]
    assert not path.exists() and list(tmp_path.iterdir()) == []
    monkeypatch.setattr(atomic_file.os, "fsync", real_fsync)
    writer.submit(params)
    assert writer.flush() and writer.writes == 1
    assert parse_eeprom(path.read_text(), str(path))["GYRO_CAL_S"] == params.gyro_cal_s


def test_calibration_write_lets_the_oserror_through_and_keeps_the_old_file(tmp_path, monkeypatch):
    import flowland_configs
    from groundstation.calibrate.toml_out import write_config_with_table
    out = tmp_path / "cal.toml"
    out.write_text("old\n")
    _full_disk(monkeypatch)
    with pytest.raises(OSError, match="No space left on device"):
        write_config_with_table(flowland_configs.DIR / "firmware.toml", out, "mag_calibration",
                                {"scale": [1.0, 1.0, 1.0]})
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["cal.toml"]
