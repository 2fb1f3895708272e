"""The calibration writer edits a user's firmware TOML however its table is written.

Each layout TOML allows for a table (a ``[header]``, dotted keys, an inline
table, multi-line arrays, sub-tables elsewhere in the file) is set and must
(a) parse to the old settings plus the new values and (b) keep every line
that held no replaced value, comments included, as the user wrote it.
"""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from groundstation.calibrate.toml_out import (ConfigWriteError, config_with_table,
                                              write_config_with_table)

NEW = {"scale": [0.5, 0.6, 0.7], "offset_gauss": [0.1, -0.2, 0.3]}

LAYOUTS = {
    "header": ('# my vehicle\na = 1  # keep me\n\n[mag_calibration]  # old fit\n'
               'scale = [1, 1, 1]  # unity\nextra = 2\n\n[b]\nc = "x"  # b comment\n'),
    "dotted keys": ('# my vehicle\na = 1  # keep me\nmag_calibration.scale = [1, 1, 1]  # unity\n'
                    'mag_calibration.extra = 2\n\n[b]\nc = "x"  # b comment\n'),
    "inline table": ('# my vehicle\na = 1  # keep me\n'
                     'mag_calibration = { scale = [1, 1, 1], extra = 2 }  # inline\n\n'
                     '[b]\nc = "x"  # b comment\n'),
    "multi-line arrays": ('# my vehicle\n[mag_calibration]\nscale = [\n  1,\n  1,\n  1,\n]  # unity\n'
                          'offset_gauss = [\n  0.0, 0.0,\n  0.0]\nextra = [\n  2,\n]\n\n'
                          '[b]\nc = "x"  # b comment\n'),
    "split table": ('# my vehicle\n[mag_calibration]\nscale = [1, 1, 1]  # unity\n\n'
                    '[b]\nc = "x"  # b comment\n\n[mag_calibration.sub]  # later\nq = 1\n'),
    "no such table yet": '# my vehicle\na = 1  # keep me\n\n[b]\nc = "x"  # b comment\n',
}


def _unchanged_lines(text: str) -> set[str]:
    """Lines that hold no key being set (so must survive to the letter)."""
    keys = tuple(NEW) + tuple(f"mag_calibration.{k}" for k in NEW)
    return {ln for ln in text.splitlines()
            if ln.strip() and not ln.lstrip().startswith(keys) and "mag_calibration = {" not in ln
            and not ln.lstrip()[:1] in "0123456789]"}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_every_layout_is_set_and_the_rest_kept(tmp_path, layout):
    base = tmp_path / "base.toml"
    base.write_text(LAYOUTS[layout])
    out = tmp_path / "out.toml"
    text = write_config_with_table(base, out, "mag_calibration", NEW)
    assert out.read_text() == text
    before, after = tomllib.loads(LAYOUTS[layout]), tomllib.loads(text)
    assert after["mag_calibration"] == {**before.get("mag_calibration", {}), **NEW}
    assert {k: v for k, v in after.items() if k != "mag_calibration"} == \
           {k: v for k, v in before.items() if k != "mag_calibration"}
    missing = _unchanged_lines(LAYOUTS[layout]) - set(text.splitlines())
    assert not missing, (missing, text)
    if "# unity" in LAYOUTS[layout]:
        assert "# unity" in text                  # a replaced value keeps its comment


def test_the_comment_names_the_writer_on_the_header_line(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(LAYOUTS["header"])
    text = config_with_table(base, "mag_calibration", NEW, comment="calibrate mag: 1000 samples")
    assert "[mag_calibration]  # calibrate mag: 1000 samples\n" in text
    base.write_text(LAYOUTS["inline table"])          # no header line: no comment, still written
    assert tomllib.loads(config_with_table(base, "mag_calibration", NEW, comment="x"))[
        "mag_calibration"]["scale"] == NEW["scale"]


def test_numpy_values_are_written_and_nonfinite_refused(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(LAYOUTS["header"])
    text = config_with_table(base, "mag_calibration",
                             {"scale": np.array([0.25, 0.5, 1.0]).astype(np.float32).tolist(),
                              "extra": np.int64(3), "offset_gauss": tuple(np.float64([1e-7, 2, 3]))})
    cal = tomllib.loads(text)["mag_calibration"]
    assert cal["extra"] == 3 and cal["scale"] == [0.25, 0.5, 1.0]
    assert math.isclose(cal["offset_gauss"][0], 1e-7)
    with pytest.raises(ConfigWriteError, match=r"base.toml: \[mag_calibration\]: .*non-finite"):
        config_with_table(base, "mag_calibration", {"scale": [1.0, float("nan"), 1.0]})


def test_a_value_in_the_tables_place_or_a_bad_base_is_refused_and_nothing_written(tmp_path):
    base, out = tmp_path / "base.toml", tmp_path / "out.toml"
    base.write_text("mag_calibration = 3\n")
    with pytest.raises(ConfigWriteError, match="is a value, not a table"):
        write_config_with_table(base, out, "mag_calibration", NEW)
    base.write_text("[mag_calibration\n")
    with pytest.raises(ConfigWriteError, match="not a valid TOML file"):
        write_config_with_table(base, out, "mag_calibration", NEW)
    with pytest.raises(ConfigWriteError, match="base config not found"):
        write_config_with_table(tmp_path / "none.toml", out, "mag_calibration", NEW)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["base.toml"]


def test_the_shipped_firmware_file_changes_only_in_the_calibrated_lines(tmp_path):
    from firmware_sim import configs
    import flowland_configs
    src = flowland_configs.DIR / "firmware.toml"
    out = tmp_path / "fw.toml"
    write_config_with_table(src, out, "mag_calibration",
                            {"scale": [0.9, 1.1, 1.0], "misalignment_rad": [0.01, 0.0, -0.02],
                             "offset_gauss": [0.1, 0.2, 0.3]}, comment="calibrate mag")
    old, new = src.read_text().splitlines(), out.read_text().splitlines()
    assert len(old) == len(new)
    changed = [(a, b) for a, b in zip(old, new) if a != b]
    assert [b for _, b in changed] == ["[mag_calibration]  # calibrate mag", "scale = [0.9, 1.1, 1.0]",
                                       "misalignment_rad = [0.01, 0.0, -0.02]",
                                       "offset_gauss = [0.1, 0.2, 0.3]"]
    assert configs.load_firmware(out).mag_calibration.scale == (0.9, 1.1, 1.0)
