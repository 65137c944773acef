"""The DBC that defines every frame of the rig; packaged so installed commands find it."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "abs_hil.dbc"


def dbc_path() -> Path:
    """Path of the packaged ``abs_hil.dbc``."""
    return Path(str(resources.files(__name__).joinpath(DBC_NAME)))
