"""One key-file reader (flightmath.mavlink_codec.read_key_file) for the three --key options.

A missing file, an empty one, a raw key cut short or a hex key of the wrong
length is refused with a message naming the file (exit 2, nothing started),
never taken silently as a passphrase.
"""
from __future__ import annotations

import pytest

from flightmath.mavlink_codec import KeyFileError, key_from_passphrase, read_key_file

RAW = bytes(range(32))


@pytest.mark.parametrize("data, key", [
    (RAW, RAW),
    (RAW.hex().encode() + b"\n", RAW),
    (RAW.hex().upper().encode(), RAW),
    (b"correct horse battery staple\n", key_from_passphrase("correct horse battery staple")),
    (b"1234\n", key_from_passphrase("1234")),            # short hex-looking: a passphrase
])
def test_good_key_files(tmp_path, data, key):
    path = tmp_path / "key"
    path.write_bytes(data)
    assert read_key_file(path) == key


BAD = {
    "empty": (b"", "empty key file"),
    "blank": (b"  \n", "empty key file"),
    "raw key cut short": (RAW[:16] + b"\xff", "17 bytes that are not text"),
    "raw key one byte too long": (RAW + b"\x00", "not one line of printable text"),
    "hex key cut short": (RAW.hex()[:-1].encode() + b"\n", "63 hex digits; a hex key has 64"),
    "two lines": (b"one\ntwo\n", "not one line"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_key_files_name_the_file(tmp_path, case):
    data, phrase = BAD[case]
    path = tmp_path / "key.txt"
    path.write_bytes(data)
    with pytest.raises(KeyFileError) as err:
        read_key_file(path)
    assert str(err.value).startswith(f"{path}: signing key: ") and phrase in str(err.value)
    assert isinstance(err.value, ValueError)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(KeyFileError, match=r"nokey: signing key: cannot read it \(No such file"):
        read_key_file(tmp_path / "nokey")


@pytest.fixture
def short_key(tmp_path):
    path = tmp_path / "short.key"
    path.write_text(RAW.hex()[:40] + "\n")
    return path


def test_firmware_sim_refuses_a_short_key_before_starting(short_key, capsys):
    from firmware_sim.cli import main
    assert main(["--key", str(short_key), "--seed", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{short_key}: signing key: 40 hex digits" in err


@pytest.mark.parametrize("command", [["link", "--connect", "/dev/ttyNOPE_key"],
                                     ["run", "--connect", "/dev/ttyNOPE_key", "--video", "0"]])
def test_groundstation_refuses_a_short_or_missing_key_before_connecting(short_key, capsys, command):
    from groundstation.cli import main
    for key in (short_key, short_key.parent / "missing.key"):
        assert main([*command, "--key", str(key)]) == 2
        err = capsys.readouterr().err
        assert f"{key}: signing key: " in err and "ttyNOPE" not in err
