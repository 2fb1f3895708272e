"""Writing calibrations where the firmware reads them: a complete ``firmware.toml``.

A calibration tool writes a *whole* firmware config, a copy of the one the
vehicle runs (``configs/firmware.toml`` by default) with the calibrated table
replaced and everything else (other tables, comments, order) kept byte for
byte.  Why a whole file and not a fragment: the firmware's loader is strict
(an unknown or missing key is an error), so the file a user gets is one the
emulator flies with as it is::

    firmware-sim --firmware calibrated.toml          # or copy it over configs/firmware.toml

Writes are atomic (:mod:`flightmath.atomic_file`): the text goes to a temporary
file in the same folder, is flushed to disk, then ``os.replace``-d over the target, so a crash or a
full disk never leaves a half-written config, and a failed calibration writes
nothing at all (the caller only gets here with a good result).
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

from flightmath import atomic_file

_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\-]+)\s*\]\s*(#.*)?$")


class ConfigWriteError(ValueError):
    """The base config cannot be read or the new table would not round-trip."""


def format_value(v) -> str:
    """A TOML literal for a number, bool, string or list of those."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigWriteError(f"cannot write a non-finite number {v!r}")
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(format_value(x) for x in v) + "]"
    if hasattr(v, "item"):          # numpy scalar
        return format_value(v.item())
    raise ConfigWriteError(f"cannot write {type(v).__name__} {v!r} as TOML")


def replace_table(text: str, table: str, values: dict, comment: str = "") -> str:
    """``text`` with the keys of ``[table]`` set to ``values``.

    Keys of the table not in ``values`` keep their original lines; a missing
    table is appended.  Other tables are untouched.
    """
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines)
                  if (m := _HEADER.match(ln)) and m.group(1) == table), None)
    header = f"[{table}]" + (f"  # {comment}" if comment else "")
    new_keys = [f"{k} = {format_value(v)}" for k, v in values.items()]
    if start is None:
        out = lines + ([""] if lines and lines[-1].strip() else []) + [header] + new_keys
        return "\n".join(out) + "\n"
    end = next((i for i in range(start + 1, len(lines)) if _HEADER.match(lines[i])), len(lines))
    body = lines[start + 1:end]
    kept = []
    for ln in body:
        key = ln.split("=", 1)[0].strip() if "=" in ln else None
        if key not in values:
            kept.append(ln)
    # Trailing blank lines stay between this table and the next.
    trailing = []
    while kept and not kept[-1].strip():
        trailing.insert(0, kept.pop())
    out = lines[:start] + [header] + new_keys + kept + trailing + lines[end:]
    return "\n".join(out) + "\n"


def config_with_table(base_path, table: str, values: dict, comment: str = "") -> str:
    """The text of ``base_path`` with ``[table]`` replaced; checked to round-trip."""
    base_path = Path(base_path)
    try:
        text = base_path.read_text(encoding="utf-8")
        original = tomllib.loads(text)
    except FileNotFoundError:
        raise ConfigWriteError(f"{base_path}: base config not found") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigWriteError(f"{base_path}: not a valid TOML file ({exc})") from None
    new_text = replace_table(text, table, values, comment)
    try:
        parsed = tomllib.loads(new_text)
    except tomllib.TOMLDecodeError:
        parsed = None

    expected = dict(original)
    expected[table] = {**original.get(table, {}), **{k: _plain(v) for k, v in values.items()}}
    if parsed != expected:
        raise ConfigWriteError(f"{base_path}: replacing [{table}] would change other settings; "
                               "is the table written in an unusual way (multi-line values, "
                               "dotted keys, inline)? Edit it by hand")
    return new_text


def _plain(v):
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v.item() if hasattr(v, "item") else v


def write_config_with_table(base_path, out_path, table: str, values: dict, comment: str = "") -> str:
    """Build and atomically write the new config; returns its text."""
    text = config_with_table(base_path, table, values, comment)
    atomic_file.write_text(out_path, text)
    return text


def read_table(path, table: str) -> dict:
    """One table of a TOML file (e.g. ``mag_ref_ned_gauss`` lives at the top: table "")."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigWriteError(f"{path}: file not found") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigWriteError(f"{path}: not a valid TOML file ({exc})") from None
    if not table:
        return data
    node = data
    for part in table.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigWriteError(f"{path}: no [{table}] table")
        node = node[part]
    return node
