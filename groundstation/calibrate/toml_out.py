"""Writing calibrations where the firmware reads them: a complete ``firmware.toml``.

A calibration tool writes a *whole* firmware config, a copy of the one the
vehicle runs (``configs/firmware.toml`` by default) with the calibrated keys of
one table set and everything else kept as the user wrote it: other tables,
comments (a replaced key keeps its end-of-line comment), blank lines, order.
The file is edited with ``tomlkit``, a style-preserving TOML parser, so the
table may be written any way TOML allows: a ``[table]`` header, dotted keys
(``mag_calibration.scale = [...]``), an inline table, multi-line arrays, or a
table whose sub-tables stand elsewhere in the file.  Why a whole file and not a
fragment: the firmware's loader is strict (an unknown or missing key is an
error), so the file a user gets is one the emulator flies with as it is::

    firmware-sim --firmware calibrated.toml          # or copy it over configs/firmware.toml

Writes are atomic (:mod:`flightmath.atomic_file`): the text goes to a temporary
file in the same folder, is flushed to disk, then ``os.replace``-d over the target,
so a crash or a full disk never leaves a half-written config, and a failed
calibration writes nothing at all (the caller only gets here with a good result).
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import tomlkit
from tomlkit.exceptions import TOMLKitError

from flightmath import atomic_file


class ConfigWriteError(ValueError):
    """The base config cannot be read, or a value cannot be written as TOML."""


def _plain(v):
    """``v`` as plain Python TOML values (numpy scalars and tuples unwrapped), checked."""
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (bool, int, float, str)):   # numpy scalar
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        raise ConfigWriteError(f"cannot write a non-finite number {v!r}")
    if not isinstance(v, (bool, int, float, str)):
        raise ConfigWriteError(f"cannot write {type(v).__name__} {v!r} as TOML")
    return v


def _table_in(doc, table: str):
    """The (possibly dotted) ``table`` of a tomlkit document, added at the end if absent."""
    node = doc
    for part in table.split("."):
        child = node.get(part)
        if child is None:
            node[part] = tomlkit.table()
            child = node[part]
        elif not isinstance(child, dict):
            raise ConfigWriteError(f"{part!r} is a value, not a table")
        node = child
    return node


def set_table_keys(text: str, table: str, values: dict, comment: str = "") -> str:
    """``text`` with the keys of ``table`` set to ``values`` (tomlkit, layout kept).

    Keys of the table not in ``values`` are untouched, new keys go at the
    table's end, a missing table is appended.  ``comment`` (who wrote the
    values) replaces the comment on the table's ``[header]`` line; a table
    without a header line of its own (dotted keys, inline) gets none.
    """
    plain = {k: _plain(v) for k, v in values.items()}
    doc = tomlkit.parse(text)
    node = _table_in(doc, table)
    for key, value in plain.items():
        node[key] = value
    if comment and isinstance(node, tomlkit.items.Table) and not node.is_super_table():
        node.comment(comment)
        node.trivia.comment_ws = "  "
    return tomlkit.dumps(doc)


def config_with_table(base_path, table: str, values: dict, comment: str = "") -> str:
    """The text of ``base_path`` with ``table``'s keys set; checked to round-trip."""
    base_path = Path(base_path)
    try:
        text = base_path.read_text(encoding="utf-8")
        original = tomllib.loads(text)
    except FileNotFoundError:
        raise ConfigWriteError(f"{base_path}: base config not found") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigWriteError(f"{base_path}: not a valid TOML file ({exc})") from None
    try:
        new_text = set_table_keys(text, table, values, comment)
        parsed = tomllib.loads(new_text)
    except ConfigWriteError as exc:
        raise ConfigWriteError(f"{base_path}: [{table}]: {exc}") from None
    except (TOMLKitError, tomllib.TOMLDecodeError) as exc:   # tomlkit disagreeing with tomllib
        raise ConfigWriteError(f"{base_path}: cannot edit [{table}] ({exc}); edit it by hand") from None
    # Belt and braces: the new file must say exactly the old one plus the new values.
    expected = dict(original)
    node = expected
    for part in table.split("."):
        node[part] = dict(node.get(part, {}))
        node = node[part]
    node.update({k: _plain(v) for k, v in values.items()})
    if parsed != expected:
        raise ConfigWriteError(f"{base_path}: setting [{table}] would change other settings; "
                               "edit it by hand")
    return new_text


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
