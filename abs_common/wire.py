"""The DBC's value tables and flag bits as Python enums.

The DBC (``dbc/abs_hil.dbc``) is the only source of these numbers: each enum here
is a static copy, so that mypy and a reader see the members, and
``tests/test_dbc.py`` compares every value and every name with the DBC's VAL_
tables; the codec refuses a DBC whose tables differ (``abs_common.codec.schema``).
The rule for names: a member's name is the VAL_ description upper-cased
(``"sensor_timeout"`` → ``SENSOR_TIMEOUT``).

A fault-flag signal's VAL_ table names each bit by the value with only that bit
set (2^n for bit n); the enums for those are :class:`enum.IntFlag`.
docs/wire-constants.md says why.
"""

from __future__ import annotations

import enum
from types import MappingProxyType
from collections.abc import Mapping

__all__ = ["AbsMode", "PlantMode", "Dtc", "EcuFault", "PlantFault", "SurfaceCode", "VALUE_TABLES",
           "FLAG_TABLES"]


class AbsMode(enum.IntEnum):
    """The ECU's mode, carried in the valve command (ValveCommand.ecu_mode)."""

    PASSIVE = 0      # ABS not intervening (below stop speed, or before first brake)
    ACTIVE = 1       # slip control running
    DEGRADED = 2     # sensor data missing/invalid: holding the last valid estimate
    FAILSAFE = 3     # ABS off, valves at base braking (inlet open, outlet closed)


class PlantMode(enum.IntEnum):
    """What the plant does with the valves (PlantStatus.plant_mode)."""

    WAITING = 0              # before the ECU's first command
    RUNNING = 1              # applying the held valve command
    VALVES_DEENERGISED = 2   # the command went stale: inlet open, outlet closed
    STOPPED = 3              # the scenario ended


class Dtc(enum.IntEnum):
    """The ECU's most recent diagnostic trouble code (EcuStatus2.dtc)."""

    NONE = 0
    SENSOR_TIMEOUT = 1
    SENSOR_INVALID = 2
    SLIP_TARGET_TIMEOUT = 3
    LOOP_OVERRUN = 4
    INTERNAL_EXCEPTION = 5
    BUS_FAULT = 6
    WHEEL_SPEED_IMPLAUSIBLE = 7     # a plausibility check (ecu.plausibility): FAILSAFE until restart
    PRESSURE_IMPLAUSIBLE = 8
    ACCELEROMETER_IMPLAUSIBLE = 9


class EcuFault(enum.IntFlag):
    """The ECU's active faults, one bit each (EcuStatus2.fault_flags)."""

    SENSOR_TIMEOUT = 1 << 0
    SENSOR_E2E = 1 << 1            # CRC or counter error
    SENSOR_RANGE = 1 << 2          # a value outside the DBC range
    SLIP_TARGET_TIMEOUT = 1 << 3
    SLIP_TARGET_E2E = 1 << 4
    OVERRUN = 1 << 5
    BUS_ERROR = 1 << 6
    EXCEPTION = 1 << 7


class PlantFault(enum.IntFlag):
    """The plant's active faults, one bit each (PlantStatus.fault_flags)."""

    COMMAND_TIMEOUT = 1 << 0       # valves de-energised
    COMMAND_E2E = 1 << 1
    SENSOR_SATURATED = 1 << 2      # a sensor value was clamped to its DBC range
    EXCEPTION = 1 << 3


class SurfaceCode(enum.IntEnum):
    """The road surface (SlipTarget.surface, PlantTruth.surface); the named ones are
    ``abs_common.params.SURFACES``, CUSTOM is a scenario's own coefficients."""

    UNKNOWN = 0
    SNOW = 1
    WET = 2
    DRY = 3
    ICE = 4
    CUSTOM = 5


# (message, signal) → the enum of its VAL_ table; the codec's schema check and the
# tests read these, so a new table is one line here.
VALUE_TABLES: Mapping[tuple[str, str], type[enum.IntEnum]] = MappingProxyType({
    ("ValveCommand", "ecu_mode"): AbsMode,
    ("SlipTarget", "surface"): SurfaceCode,
    ("EcuStatus2", "dtc"): Dtc,
    ("PlantTruth", "surface"): SurfaceCode,
    ("PlantStatus", "plant_mode"): PlantMode,
})
FLAG_TABLES: Mapping[tuple[str, str], type[enum.IntFlag]] = MappingProxyType({
    ("EcuStatus2", "fault_flags"): EcuFault,
    ("PlantStatus", "fault_flags"): PlantFault,
})
