"""Booting the guest: the QEMU command line, the control share, the relays of the
command's output, and the exit-status protocol.

The control share ("ctl", a host temp dir mounted at /ctl in the guest) carries the
run's settings in (``config``, ``run.sh``) and the guest's reports out (``started``,
``rc``, ``error``, ``finished``: see init.sh). :func:`command_status` turns those
reports into the wrapper's exit status.
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

from . import EXIT_GUEST, EXIT_TIMEOUT, PROG, log

# 9p options for the read-only host root. cache=loose lets the guest cache metadata
# and pages (a big win for Python imports); fine because the export is read-only
# for the guest's lifetime.
HOST_9P_OPTS = "msize=512000,cache=loose"

# Extra kernel arguments. mitigations=off: this throwaway guest runs only trusted
# code, and the mitigations slow system calls down under emulation.
KERNEL_ARGS = "mitigations=off"

QBOOT = Path("/usr/share/qemu/qboot.rom")   # faster than SeaBIOS for -kernel boots

# Host environment variables passed into the guest when set.
PASSED_ENV = (
    "PATH", "HOME", "USER", "LOGNAME", "LANG", "LANGUAGE", "LC_ALL", "LC_CTYPE",
    "TZ", "PYTHONPATH", "VIRTUAL_ENV", "PYENV_ROOT", "PYENV_VERSION", "CI",
    "PYTEST_ADDOPTS", "PY_COLORS", "NO_COLOR", "FORCE_COLOR", "HYPOTHESIS_PROFILE",
    "HYPOTHESIS_STORAGE_DIRECTORY", "MPLCONFIGDIR", "MPLBACKEND", "XDG_CACHE_HOME",
)
# Defaults that point tools which write next to the code or under $HOME (read-only
# in the guest) at the writable /tmp instead.
WRITABLE_DEFAULTS = {
    "HYPOTHESIS_STORAGE_DIRECTORY": "/tmp/.hypothesis",
    "MPLCONFIGDIR": "/tmp/.matplotlib",
    "XDG_CACHE_HOME": "/tmp/.cache",
}
DEFAULT_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
STREAMS = ("stdout", "stderr")


class BadEnv(ValueError):
    """A malformed --env item."""


def guest_env(extra: Sequence[str], *, cwd: str, out: str, environ: Mapping[str, str],
              tty: tuple[bool, bool], uid: int) -> dict[str, str]:
    """The command's whole environment in the guest (it starts from an empty one).

    ``extra``: ``NAME=VALUE`` items, or a bare ``NAME`` to copy the host's value.
    ``tty``: whether the host's stdout and stderr are terminals.

    Raises:
        BadEnv: an item that is not NAME=VALUE or NAME.
    """
    env = {name: environ[name] for name in PASSED_ENV if name in environ}
    env.setdefault("PATH", DEFAULT_PATH)
    env.setdefault("HOME", "/root" if uid == 0 else "/tmp")
    env["TERM"] = environ.get("TERM", "dumb") if tty[0] else "dumb"
    for name, value in WRITABLE_DEFAULTS.items():
        env.setdefault(name, value)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["TMPDIR"] = "/tmp"
    env["PWD"] = cwd
    env["VCAN_GUEST"] = "1"
    env["VCAN_GUEST_OUT"] = out
    for item in extra:
        name, eq, value = item.partition("=")
        if not name or not name.replace("_", "a").isalnum() or name[0].isdigit():
            raise BadEnv(f"bad --env {item!r} (expected NAME=VALUE or NAME)")
        if eq:
            env[name] = value
        elif name in environ:
            env[name] = environ[name]
    if not all(tty):
        env.setdefault("PYTHONUNBUFFERED", "1")   # stream Python's output live over virtio-serial
    return env


def run_script(cwd: str, env: Mapping[str, str], cmd: Sequence[str]) -> str:
    """``run.sh``: what the guest's ``sh -c`` runs (the command, in ``cwd``, with
    exactly ``env``). A ``cwd`` that does not exist gives status 125."""
    q = shlex.quote
    return (f"cd {q(cwd)} || exit {EXIT_GUEST}\n"
            f"exec /usr/bin/env -i {' '.join(q(f'{k}={v}') for k, v in env.items())} "
            f"{' '.join(q(c) for c in cmd)}\n")


@dataclass(frozen=True)
class Guest:
    """One boot: the QEMU binary, kernel and initramfs, shares and streams."""

    qemu: str
    image: Path
    initrd: Path
    out: Path                  # the writable share, at the same path in the guest
    ctl: Path                  # the control share (also holds the sockets and the console log)
    cpus: int = 2
    memory: int = 2048         # MiB
    tty: tuple[bool, bool] = (False, False)   # is the host's stdout, stderr a terminal
    verbose: bool = False
    bios: Path | None = None   # None: QEMU's default (SeaBIOS)
    append: str = KERNEL_ARGS

    @property
    def console_log(self) -> Path:
        return self.ctl / "console.log"

    def socket_path(self, stream: str) -> Path:
        return self.ctl / f"{stream}.sock"

    def guest_devices(self) -> dict[str, str]:
        """Where the command's stdout and stderr go in the guest: a tty (when the
        host's stream is a terminal, so the command sees one too) or the name of a
        virtio-serial port (much faster than an emulated UART)."""
        ttys = {"stdout": "/dev/ttyS1", "stderr": "/dev/ttyS2"}
        return {name: ttys[name] if is_tty else f"vcan-guest.{name}"
                for name, is_tty in zip(STREAMS, self.tty, strict=True)}


def qemu_command(g: Guest) -> list[str]:
    """The QEMU command line for ``g``: TCG, the kernel console to a log file (ttyS0),
    the host root read-only, the out and ctl shares writable, and each output stream
    on a unix socket as a tty (ttyS1 stdout, ttyS2 stderr) or a virtio-serial port."""
    cmd = [g.qemu, "-nodefaults", "-no-user-config", "-no-reboot"]
    if g.bios is not None:
        cmd += ["-bios", str(g.bios)]
    cmd += [
        "-accel", "tcg", "-cpu", "max", "-machine", "pc",
        "-smp", str(g.cpus), "-m", str(g.memory),
        "-display", "none",
        "-kernel", str(g.image), "-initrd", str(g.initrd),
        "-append", f"console=ttyS0 {'' if g.verbose else 'quiet '}panic=-1 {g.append}".rstrip(),
        "-virtfs", "local,path=/,mount_tag=host,security_model=none,readonly=on,multidevs=remap",
        "-virtfs", f"local,path={g.out},mount_tag=out,security_model=none,multidevs=remap",
        "-virtfs", f"local,path={g.ctl},mount_tag=ctl,security_model=none",
        "-chardev", f"file,id=console,path={g.console_log}", "-serial", "chardev:console",
        "-device", "virtio-serial-pci,id=vser",
    ]
    for name, dev in g.guest_devices().items():
        cmd += ["-chardev", f"socket,id={name},path={g.socket_path(name)}"]
        if dev.startswith("/dev/tty"):
            cmd += ["-serial", f"chardev:{name}"]
        else:
            cmd += ["-device", f"virtserialport,bus=vser.0,chardev={name},name={dev}"]
            if name == "stdout":
                cmd += ["-serial", "null"]   # keep the numbering: stderr's tty is ttyS2
    return cmd


def write_ctl(g: Guest, *, cwd: str, env: Mapping[str, str], cmd: Sequence[str], host_ip: str,
              keep_tmp: str, rows: int, cols: int, host_9p_opts: str = HOST_9P_OPTS) -> None:
    """The control share's inputs: ``config`` (shell variables init.sh sources) and ``run.sh``."""
    q = shlex.quote
    dev = g.guest_devices()
    (g.ctl / "config").write_text(
        f"OUT={q(str(g.out))}\nHOST_IP={q(host_ip)}\nKEEP_TMP={q(keep_tmp)}\n"
        f"HOST_9P_OPTS={q(host_9p_opts)}\nSTDOUT={q(dev['stdout'])}\n"
        f"STDERR={q(dev['stderr'])}\nROWS={rows}\nCOLS={cols}\n")
    (g.ctl / "run.sh").write_text(run_script(cwd, env, cmd))


class Status(NamedTuple):
    code: int                  # the wrapper's exit status
    message: str | None        # what to tell the user, if anything
    guest_failed: bool         # the command did not run or report: show the console log


def command_status(ctl: Path) -> Status:
    """The exit status the guest reported in ``ctl``.

    ``error`` (the guest gave up before the command ran) or no readable ``rc`` gives
    125; else the command's status (128+N for a death by signal N, as sh reports it),
    with a warning when the guest did not get to ``finished``.
    """
    error = ctl / "error"
    if error.exists():
        return Status(EXIT_GUEST, f"the guest failed: {error.read_text().strip()}", True)
    try:
        rc = int((ctl / "rc").read_text().strip())
    except (OSError, ValueError):
        return Status(EXIT_GUEST, "the guest stopped before reporting the command's exit status", True)
    if not (ctl / "finished").exists():
        return Status(rc, "warning: the guest did not shut down cleanly; output may be incomplete", False)
    return Status(rc, None, False)


class Relay(threading.Thread):
    """Copies what the guest writes to one output port onto a host stream."""

    def __init__(self, listener: socket.socket, sink: BinaryIO) -> None:
        super().__init__(daemon=True)
        self.listener = listener
        self.sink = sink
        self.conn: socket.socket | None = None
        self.give_up = threading.Event()   # set when QEMU is gone

    def run(self) -> None:
        self.listener.settimeout(0.2)
        while self.conn is None:
            try:
                self.conn, _ = self.listener.accept()
            except TimeoutError:
                if self.give_up.is_set():
                    return   # QEMU exited without ever connecting
            except OSError:
                return
        self.conn.settimeout(None)
        with self.conn:
            while True:
                try:
                    chunk = self.conn.recv(65536)
                except OSError:
                    break
                if not chunk:
                    break
                try:
                    self.sink.write(chunk)
                    self.sink.flush()
                except (OSError, ValueError):
                    pass   # the host side closed (| head): keep draining the guest


def _show_console(path: Path, n: int) -> None:
    if path.exists():
        lines = path.read_text(errors="replace").splitlines()
        if lines:
            log(f"last lines of the guest console (of {len(lines)}):")
            for line in lines[-n:]:
                print(f"  | {line}", file=sys.stderr)


def run(g: Guest, *, timeout: float) -> int:
    """Boot ``g`` (its ctl share written by :func:`write_ctl`), relay the command's
    output to this process's stdout and stderr, and return the exit status: the
    command's, or 124 (``timeout`` s passed, boot included; 0 = none), 125 (the guest
    failed), 128+N (this process got signal N: KeyboardInterrupt with ``signum``).
    QEMU is killed on every path out."""
    qemu_cmd = qemu_command(g)
    relays = []
    for name, host_stream in zip(STREAMS, (sys.stdout, sys.stderr), strict=True):
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        listener.bind(str(g.socket_path(name)))
        listener.listen(1)
        relays.append(Relay(listener, host_stream.buffer))
    q = shlex.quote
    if g.verbose:
        log("qemu: " + " ".join(q(c) for c in qemu_cmd))
        log("guest command: " + (g.ctl / "run.sh").read_text().strip())

    t0 = time.monotonic()
    proc = subprocess.Popen(qemu_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    killing = threading.Event()   # set once we kill QEMU ourselves

    def pump_qemu() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if killing.is_set() and b"terminating on signal" in line:
                continue
            sys.stderr.write(f"{PROG}: qemu: {line.decode(errors='replace')}")
            sys.stderr.flush()

    pump = threading.Thread(target=pump_qemu, daemon=True)
    pump.start()
    for r in relays:
        r.start()

    started_at = None
    deadline = t0 + timeout if timeout > 0 else None
    status = None
    try:
        while True:
            try:
                proc.wait(timeout=0.05)
                break
            except subprocess.TimeoutExpired:
                pass
            if started_at is None and (g.ctl / "started").exists():
                started_at = time.monotonic()
            if deadline is not None and time.monotonic() > deadline:
                status = EXIT_TIMEOUT
                break
    except KeyboardInterrupt as e:
        status = 128 + getattr(e, "signum", signal.SIGINT)
    finally:
        if proc.poll() is None:
            killing.set()
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    t_end = time.monotonic()
    for r in relays:
        r.give_up.set()
        r.join(timeout=10)
        r.listener.close()
    pump.join(timeout=2)

    if started_at is None and (g.ctl / "started").exists():
        started_at = t_end
    if g.verbose or status is not None:
        boot = f"{started_at - t0:.1f} s" if started_at else "n/a"
        started = g.ctl / "started"
        guest_up = started.read_text().split()[0] if started.exists() else "?"
        log(f"boot to command: {boot} (guest kernel uptime {guest_up} s), total {t_end - t0:.1f} s")
    if g.verbose:
        _show_console(g.console_log, 1000)
    if status == EXIT_TIMEOUT:
        log(f"TIMEOUT: the guest ran for more than {timeout:g} s and was killed")
        if not g.verbose:
            _show_console(g.console_log, 40)
        return EXIT_TIMEOUT
    if status is not None:
        log(f"interrupted by {signal.Signals(status - 128).name}; the guest was killed")
        return status
    result = command_status(g.ctl)
    if result.message:
        log(result.message + (f" (qemu exit status {proc.returncode})" if result.guest_failed else ""))
    if result.guest_failed and not g.verbose:
        _show_console(g.console_log, 40)
    return result.code


def host_9p_opts() -> str:
    """The 9p options for the host root: ``VCAN_GUEST_9P_OPTS`` or the default."""
    return os.environ.get("VCAN_GUEST_9P_OPTS", HOST_9P_OPTS)
