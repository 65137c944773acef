"""Bad scenario, config and DBC files: each gives one clear error naming the file,
the key and what was expected."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from abs_common.codec import Codec
from abs_common.errors import ConfigError, DbcError
from dbc import dbc_path
from ecu.node import EcuConfig
from plant_sim.node import PlantNodeConfig
from plant_sim.scenario import load_scenario

GOOD = """
name = "t"
stop_speed = 1.0
duration = 2.0
[initial]
vehicle_speed = 30.0
[[surfaces]]
at = 0.0
name = "snow"
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_good_file_loads(tmp_path):
    assert load_scenario(write(tmp_path, GOOD)).name == "t"


@pytest.mark.parametrize("old, new, key, expected", [
    ('duration = 2.0', 'duration = "long"', "duration", "number"),            # wrong type
    ('duration = 2.0', 'duration = -1.0', "duration", ""),                    # negative
    ('duration = 2.0', 'duration = 1e9', "duration", ""),                     # absurd
    ('stop_speed = 1.0', 'stop_speed = true', "stop_speed", ""),              # a bool is not a number
    ('vehicle_speed = 30.0', 'vehicle_speed = 3000.0', "initial.vehicle_speed", ""),
    ('vehicle_speed = 30.0', 'speed = 30.0', "initial.", ""),                 # unknown / missing key
    ('name = "snow"', 'name = "lava"', "surfaces[0].name", "custom"),        # unknown surface
    ('at = 0.0', 'at = 0.5', "surfaces[0].at", "0"),
    ('[[surfaces]]\nat = 0.0\nname = "snow"', '', "surfaces", "[[surfaces]]"),
    ('name = "t"', 'name = 3', "name", "string"),
    ('[initial]', '[initial]\nwheel_speed = -5.0', "initial.wheel_speed", ""),
    ('name = "t"', 'name = "t"\ncolour = "red"', "colour", "unknown key"),
])
def test_bad_scenario_values_name_file_key_and_expectation(tmp_path, old, new, key, expected):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    text = str(info.value)
    assert str(path) in text
    assert key in text
    assert "expected" in text and expected in text


def test_not_toml_and_missing_scenario(tmp_path):
    with pytest.raises(ConfigError, match="valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
    with pytest.raises(ConfigError, match="existing TOML file"):
        load_scenario(tmp_path / "nope.toml")


# --------------------------------------------------- files that are not a scenario's text

ROOT = Path(__file__).resolve().parent.parent
NEGATIVE_FRICTION = GOOD.replace('name = "snow"', 'name = "snow"\nC = 4.0')      # μ < 0 past λ ≈ 0.3


def _binary(tmp_path: Path) -> Path:
    path = tmp_path / "binary.toml"
    path.write_bytes(bytes(range(256)) * 4)          # the bytes of a binary file: not UTF-8
    return path


def _latin1(tmp_path: Path) -> Path:
    path = tmp_path / "latin1.toml"
    path.write_bytes(GOOD.replace('"t"', '"Route de la Forêt"').encode("latin-1"))
    return path


def _directory(tmp_path: Path) -> Path:
    path = tmp_path / "folder.toml"
    path.mkdir()
    return path


def _socket(tmp_path: Path) -> Path:
    """A path that exists but cannot be opened for reading (a Unix socket: ENXIO, even as root)."""
    path = tmp_path / "sock.toml"
    server = socket.socket(socket.AF_UNIX)
    server.bind(str(path))
    server.close()                                   # the socket file stays; nobody listens
    return path


def _negative(tmp_path: Path) -> Path:
    return write(tmp_path, NEGATIVE_FRICTION, "negative.toml")


CASES = {
    "binary": (_binary, r"\(file\): expected a UTF-8 text file \(TOML\): byte 0x80 at offset 128 is not UTF-8"),
    "latin1": (_latin1, r"\(file\): expected a UTF-8 text file \(TOML\): byte 0xea at offset \d+ is not UTF-8"),
    "directory": (_directory, r"\(file\): expected a scenario file \(TOML\), not a directory"),
    "unreadable": (_socket, r"\(file\): expected a readable file \(No such device or address\)"),
    "negative-friction": (_negative, r"surfaces\[0\]: expected B, C, D, E giving μ\(λ\) ≥ 0 for every slip λ"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_file_that_is_not_a_scenario_gives_one_config_error_naming_it(tmp_path, case):
    make, message = CASES[case]
    path = make(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert re.fullmatch(rf"{re.escape(str(path))}: {message}.*", str(info.value)), str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file whatever its mode (the socket case covers it)")
def test_a_file_without_read_permission_names_it(tmp_path):
    path = write(tmp_path, GOOD)
    path.chmod(0)
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}: \(file\): expected a readable file"):
        load_scenario(path)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_cli_says_it_in_one_line_and_exits_2(tmp_path, case):
    make, message = CASES[case]
    path = make(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-m", "abs_hil.cli", "sim", str(path)], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr                 # no traceback
    assert re.fullmatch(rf"abs-hil sim: {re.escape(str(path))}: {message}.*", lines[0]), lines[0]
    assert done.stdout == ""


# ------------------------------------------------------------------------------ DBC

def test_missing_dbc_names_the_file(tmp_path):
    path = tmp_path / "missing.dbc"
    with pytest.raises(DbcError) as info:
        Codec(path)
    assert str(path) in str(info.value) and "readable DBC" in str(info.value)


def test_malformed_dbc_names_the_file(tmp_path):
    path = write(tmp_path, "this is not a DBC\nBO_ 12 x: y\n", "bad.dbc")
    with pytest.raises(DbcError) as info:
        Codec(path)
    assert str(path) in str(info.value) and "valid DBC" in str(info.value)


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace(" SG_ wheel_speed :", " SG_ wheel_speedX :"), "wheel_speed"),          # signal renamed
    (lambda t: t.replace('BA_ "E2EDataID" BO_ 256 161;', ""), "E2EDataID"),                  # E2E attribute gone
    (lambda t: t.replace("BO_ 272 ValveCommand: 5 ECU", "BO_ 272 ValveCmd: 5 ECU")
     .replace("ValveCommand_", "ValveCmd_"), "ValveCommand"),                                 # message renamed
    (lambda t: t.replace("PlantSensors_Counter : 8|4@1+", "PlantSensors_Counter : 8|8@1+"), "PlantSensors_Counter"),
])
def test_a_dbc_whose_layout_does_not_match_names_file_and_what_is_missing(tmp_path, edit, key):
    text = Path(dbc_path()).read_text()
    changed = edit(text)
    assert changed != text
    path = write(tmp_path, changed, "changed.dbc")
    with pytest.raises(ConfigError) as info:
        Codec(path)
    message = str(info.value)
    assert str(path) in message, message
    assert re.search(key, message), message
    assert "expected" in message


# ------------------------------------------------------------------ node configuration

@pytest.mark.parametrize("kwargs, key", [
    (dict(dt=-1e-3), "dt"), (dict(dt=1.0), "dt"), (dict(trigger="sometimes"), "trigger"),
    (dict(stop_speed=-1.0), "stop_speed"), (dict(peer_timeout=0.0), "peer_timeout"),
    (dict(default_slip_target=2.0), "default_slip_target"), (dict(clock="lockstep", trigger="timer"), "trigger"),
    (dict(dt=1e-9), "dt"),
])
def test_bad_ecu_config(kwargs, key):
    with pytest.raises(ConfigError) as info:
        EcuConfig(**kwargs)
    assert str(info.value).startswith(key) and "expected" in str(info.value)


@pytest.mark.parametrize("kwargs, key", [
    (dict(dt=0.0), "dt"), (dict(clock="sundial"), "clock"), (dict(resend_after=-1.0), "resend_after"),
    (dict(peer_timeout=1e9), "peer_timeout"),
])
def test_bad_plant_config(kwargs, key):
    with pytest.raises(ConfigError) as info:
        PlantNodeConfig(**kwargs)
    assert str(info.value).startswith(key) and "expected" in str(info.value)
