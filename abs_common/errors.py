"""One small error hierarchy, subclassing the built-ins as python-control does."""

from __future__ import annotations


class AbsHilError(Exception):
    """Base of every error abs-hil raises on purpose."""


class ConfigError(AbsHilError, ValueError):
    """A configuration or scenario value is wrong.

    The message names the file (when there is one), the key and what was expected.
    """

    def __init__(self, key: str, expected: str, got: object = None, *, source: str | None = None):
        self.key = key
        self.expected = expected
        self.got = got
        self.source = source
        where = f"{source}: " if source else ""
        got_text = "" if got is None else f", but got {got!r}"
        super().__init__(f"{where}{key}: expected {expected}{got_text}")

    def in_file(self, source: str | None) -> ConfigError:
        """This error naming ``source`` as its file, unless it names one already or there is none."""
        if self.source is not None or source is None:
            return self
        return type(self)(self.key, self.expected, self.got, source=source)


class CodecError(AbsHilError, ValueError):
    """A frame cannot be encoded or decoded (unknown ID, bad length, out of range)."""


class DbcError(ConfigError):
    """The DBC is missing, malformed, or does not match what the code expects."""


class BusFault(AbsHilError, OSError):
    """The CAN interface failed (down, gone, bus-off, buffer full)."""


class PeerMissing(AbsHilError, TimeoutError):
    """The other node did not answer within its timeout (no ECU on the bus, or it died)."""


class RunFailed(AbsHilError):
    """A started run did not complete: a process or the transport died, the peer did not
    answer, the run timed out or was interrupted. ``reason`` is one line naming the
    process; ``exit_code`` the command's exit status for it; ``result`` what was
    measured until then (or None)."""

    def __init__(self, reason: str, *, exit_code: int = 4, result: object = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.exit_code = exit_code
        self.result = result
