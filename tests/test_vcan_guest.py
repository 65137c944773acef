"""tools/vcan-guest on the host: the parts that do not need a guest.

The initramfs archive read back with an independent newc reader, the choice of
kernel modules (from modules.dep, or from each module's .modinfo), the kernel
cache built from a real (small) .deb, the QEMU command line, the command script
and exit-status protocol (run by the host's sh), the relays, and the refusals that
name the missing package. The boot itself is exercised by the vcan suite, which
runs in the guest.
"""

from __future__ import annotations

import gzip
import io
import json
import lzma
import os
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))      # tools/ is not on the path

from vcan_guest import EXIT_GUEST, Missing, qemu
from vcan_guest.elf import is_static_x86_64, modinfo_depends
from vcan_guest.initramfs import INIT_SCRIPT, build_initramfs, find_busybox
from vcan_guest.kernel import (CACHE_STAMP, GUEST_MODULES, Kernel, ModuleTree, modname, parse_modules_dep,
                               prepare_kernel, resolve_kernel, select_modules)

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tools" / "vcan-guest"


# ------------------------------------------------------------------ test data builders


def make_elf(*, sections: dict[str, bytes] | None = None, interp: bool = False, machine: int = 62) -> bytes:
    """A little-endian ELF64 file: named sections (a module's .modinfo) and, for an
    executable, one program header (PT_INTERP when dynamically linked, else PT_LOAD)."""
    sections = sections or {}
    names = b"\0" + b"".join(n.encode() + b"\0" for n in [*sections, ".shstrtab"])
    phnum = 1
    body = bytearray(64 + 56 * phnum)
    placed = []
    for name, data in [*sections.items(), (".shstrtab", names)]:
        placed.append((names.index(name.encode() + b"\0"), len(body), len(data)))
        body += data
    shoff = len(body)
    body += bytes(64)   # the null section
    for name_off, offset, size in placed:
        body += struct.pack("<IIQQQQIIQQ", name_off, 1, 0, 0, offset, size, 0, 0, 1, 0)
    shnum = len(placed) + 1
    ident = b"\x7fELF" + bytes([2, 1, 1]) + bytes(9)
    struct.pack_into("<16sHHIQQQIHHHHHH", body, 0, ident, 2, machine, 1, 0, 64, shoff, 0, 64, 56, phnum,
                     64, shnum, shnum - 1)
    struct.pack_into("<IIQQQQQQ", body, 64, 3 if interp else 1, 5, 0, 0, 0, 0, 0, 0x1000)
    return bytes(body)


def make_module(depends: list[str]) -> bytes:
    modinfo = b"license=GPL\0" + b"depends=" + ",".join(depends).encode() + b"\0"
    return make_elf(sections={".text": b"\xc3", ".modinfo": modinfo})


class Entry(NamedTuple):
    name: str
    mode: int
    uid: int
    gid: int
    rdev: tuple[int, int]
    data: bytes


def read_newc(archive: bytes) -> list[Entry]:
    """Parse a newc cpio archive (as the kernel's initramfs unpacker does), checking
    the magic, the 4-byte alignment of names and data, and the closing trailer."""
    entries, pos = [], 0
    while True:
        assert archive[pos:pos + 6] == b"070701", f"bad magic at {pos}"
        f = [int(archive[pos + 6 + 8 * i:pos + 14 + 8 * i], 16) for i in range(13)]
        namesize, filesize = f[11], f[6]
        name_at = pos + 110
        name = archive[name_at:name_at + namesize]
        assert name.endswith(b"\0") and b"\0" not in name[:-1]
        data_at = (name_at + namesize + 3) // 4 * 4
        assert archive[name_at + namesize:data_at] == bytes(data_at - name_at - namesize)
        data = archive[data_at:data_at + filesize]
        pos = (data_at + filesize + 3) // 4 * 4
        if name == b"TRAILER!!!\0":
            assert archive[pos:] == bytes(len(archive) - pos)
            return entries
        entries.append(Entry(name[:-1].decode(), f[1], f[2], f[3], (f[9], f[10]), data))


def static_busybox(tmp_path: Path) -> Path:
    path = tmp_path / "busybox"
    path.write_bytes(make_elf(sections={".text": b"static busybox"}))
    return path


def kernel_dir_with_modules(tmp_path: Path, names: list[str]) -> Path:
    kdir = tmp_path / "linux-image-test_1"
    (kdir / "modules").mkdir(parents=True)
    for n in names:
        (kdir / "modules" / f"{n}.ko").write_bytes(make_module([]) + n.encode())
    (kdir / "modules" / "order").write_text("".join(f"{n}\n" for n in names))
    return kdir


# ------------------------------------------------------------------ module selection


MODULES_DEP = """\
kernel/net/can/can.ko:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko
kernel/drivers/net/can/dev/can-dev.ko:
kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/netfs/netfs.ko kernel/fs/fscache/fscache.ko.xz
kernel/net/9p/9pnet.ko:
kernel/fs/netfs/netfs.ko:
kernel/fs/fscache/fscache.ko.xz: kernel/fs/netfs/netfs.ko
"""


def test_modules_dep_lines_become_module_names():
    deps = parse_modules_dep(MODULES_DEP)
    assert deps["can_raw"] == ["can"]
    assert deps["vcan"] == ["can_dev"]
    assert deps["9p"] == ["9pnet", "netfs", "fscache"]
    assert deps["can"] == []
    assert modname("kernel/net/can/can-raw.ko.zst") == "can_raw"


def _tree(tmp_path: Path, files: dict[str, bytes], *, modules_dep: str | None, builtin: str = "") -> ModuleTree:
    release = tmp_path / "lib" / "modules" / "9.9.9-test"
    for rel, data in files.items():
        (release / rel).parent.mkdir(parents=True, exist_ok=True)
        (release / rel).write_bytes(data)
    if modules_dep is not None:
        (release / "modules.dep").write_text(modules_dep)
    (release / "modules.builtin").write_text(builtin)
    return ModuleTree.scan(release)


def test_dependencies_from_modules_dep_load_first_and_once(tmp_path):
    files = {line.split(":")[0]: b"not an ELF: modules.dep is the source" for line in MODULES_DEP.splitlines()}
    tree = _tree(tmp_path, files, modules_dep=MODULES_DEP, builtin="kernel/drivers/virtio/virtio.ko\n")
    order, notes = select_modules(tree, ["9p", "can-raw", "vcan", "virtio", "no-such-module", "can"])
    assert order == ["9pnet", "netfs", "fscache", "9p", "can", "can_raw", "can_dev", "vcan"]
    assert notes == {"virtio": "built-in", "no_such_module": "absent"}


def test_dependencies_from_modinfo_when_the_package_ships_no_modules_dep(tmp_path):
    files = {
        "kernel/net/can/can.ko": make_module([]),
        "kernel/net/can/can-raw.ko.xz": lzma.compress(make_module(["can"])),
        "kernel/drivers/net/can/dev/can-dev.ko.gz": gzip.compress(make_module([])),
        "kernel/drivers/net/can/vcan.ko": make_module(["can-dev"]),
    }
    tree = _tree(tmp_path, files, modules_dep=None)
    assert tree.modules_dep is None
    order, notes = select_modules(tree, ["vcan", "can-raw"])
    assert order == ["can_dev", "vcan", "can", "can_raw"]
    assert notes == {}
    assert tree.data("can_raw").startswith(b"\x7fELF")   # decompressed


def test_a_dependency_cycle_does_not_hang(tmp_path):
    files = {"kernel/a.ko": make_module(["b"]), "kernel/b.ko": make_module(["a"])}
    order, _ = select_modules(_tree(tmp_path, files, modules_dep=None), ["a"])
    assert sorted(order) == ["a", "b"]


def test_modinfo_of_a_real_debian_module():
    cached = sorted((REPO / ".cache" / "vcan-guest").glob("linux-image-*/modules/can-raw.ko"))
    if not cached:
        pytest.skip("no cached Debian kernel (tools/vcan-guest --prepare makes one)")
    assert modinfo_depends(cached[-1].read_bytes()) == ["can"]
    assert modinfo_depends(cached[-1].with_name("can.ko").read_bytes()) == []


# ------------------------------------------------------------------ prerequisites


def test_a_static_busybox_is_accepted_and_a_dynamic_one_refused_naming_the_package(tmp_path):
    good = static_busybox(tmp_path)
    assert find_busybox((str(tmp_path / "absent"), str(good))) == good.resolve()
    dynamic = tmp_path / "dynamic-busybox"
    dynamic.write_bytes(make_elf(sections={".text": b"x"}, interp=True))
    with pytest.raises(Missing, match="not a static x86-64 busybox: apt-get install busybox-static"):
        find_busybox((str(dynamic),))
    with pytest.raises(Missing, match="busybox not found: apt-get install busybox-static"):
        find_busybox((str(tmp_path / "absent"),))
    assert not is_static_x86_64(Path(sys.executable).resolve().read_bytes())   # a real dynamic ELF
    assert not is_static_x86_64(make_elf(machine=183))                        # aarch64


def _without_tools(tmp_path: Path) -> dict[str, str]:
    empty = tmp_path / "empty-path"
    empty.mkdir()
    return {**os.environ, "PATH": str(empty), "VCAN_GUEST_CACHE": str(tmp_path / "cache")}


def test_a_run_without_qemu_exits_2_naming_the_package(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--", "true"], env=_without_tools(tmp_path),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "missing prerequisite: qemu-system-x86_64 not found: apt-get install qemu-system-x86" in r.stderr


def test_check_lists_what_is_missing_and_exits_1(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--check"], env=_without_tools(tmp_path),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "MISSING  qemu-system-x86_64: qemu-system-x86_64 not found: apt-get install qemu-system-x86" in r.stdout
    assert "MISSING  kernel package: no kernel package available and none cached" in r.stdout


def test_usage_errors_exit_2(tmp_path):
    for argv in ([], ["--check", "--", "true"], ["--cpus", "0", "--", "true"]):
        r = subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, argv
        assert "vcan-guest: error:" in r.stderr


# ------------------------------------------------------------------ kernel cache


def _deb(tmp_path: Path, *, drop: str = "", version: str = "9.9.9-1") -> Path:
    """A real (tiny) kernel .deb: a fake vmlinuz and the guest's modules as ELF files
    with .modinfo, some compressed; virtio_ring is built in."""
    if not shutil.which("dpkg-deb"):
        pytest.skip("dpkg-deb not found (a Debian host is needed anyway)")
    root = tmp_path / "pkg"
    release = root / "lib" / "modules" / "9.9.9-test"
    (root / "DEBIAN").mkdir(parents=True)
    (root / "DEBIAN" / "control").write_text(
        f"Package: linux-image-9.9.9-test\nVersion: {version}\nArchitecture: amd64\n"
        "Maintainer: test <test@example.org>\nDescription: a test kernel\n")
    (root / "boot").mkdir()
    (root / "boot" / "vmlinuz-9.9.9-test").write_bytes(b"not a bzImage")
    needs = {"9p": ["9pnet", "netfs", "fscache"], "9pnet_virtio": ["9pnet", "virtio"], "fscache": ["netfs"],
             "can-raw": ["can"], "vcan": ["can-dev"], "virtio_pci": ["virtio_pci_legacy_dev",
             "virtio_pci_modern_dev", "virtio"], "virtio_console": ["virtio"], "virtio": []}
    for m in GUEST_MODULES:
        if m in ("virtio_ring", drop):
            continue
        data = make_module(needs.get(m, []))
        rel = release / "kernel" / "x" / (f"{m}.ko.xz" if m.startswith("can") else f"{m}.ko")
        rel.parent.mkdir(parents=True, exist_ok=True)
        rel.write_bytes(lzma.compress(data) if rel.name.endswith(".xz") else data)
    (release / "modules.builtin").write_text("kernel/drivers/virtio/virtio_ring.ko\n")
    deb = tmp_path / f"linux-image-9.9.9-test_{version}_amd64.deb"
    subprocess.run(["dpkg-deb", "--root-owner-group", "-Zgzip", "--build", str(root), str(deb)],
                   check=True, capture_output=True)
    return deb


def _cached_kernel(tmp_path: Path, deb: Path) -> Kernel:
    kernel = Kernel("linux-image-9.9.9-test", "9.9.9-1", tmp_path / "cache")
    kernel.dir.mkdir(parents=True)
    shutil.copy(deb, kernel.dir / deb.name)
    return kernel


def test_the_cache_is_built_from_the_deb_once_and_rebuilt_for_a_new_stamp(tmp_path):
    kernel = _cached_kernel(tmp_path, _deb(tmp_path))
    assert not kernel.ready
    prepare_kernel(kernel)   # apt knows no such package: success means no download was tried
    assert kernel.ready and (kernel.dir / "ready").read_text() == CACHE_STAMP + "\n"
    order = kernel.module_order()
    for later, earlier in (("9p", "9pnet"), ("9p", "fscache"), ("fscache", "netfs"), ("can-raw", "can"),
                           ("vcan", "can-dev"), ("virtio_pci", "virtio"), ("9pnet_virtio", "virtio")):
        assert order.index(earlier) < order.index(later), (earlier, later)
    assert sorted(order) == sorted(m for m in GUEST_MODULES if m != "virtio_ring")
    assert (kernel.dir / "modules" / "can-raw.ko").read_bytes().startswith(b"\x7fELF")   # decompressed
    meta = json.loads((kernel.dir / "meta.json").read_text())
    assert meta["skipped"] == {"virtio_ring": "built-in"} and meta["dependencies_from"] == ".modinfo"
    assert (meta["package"], meta["version"]) == ("linux-image-9.9.9-test", "9.9.9-1")
    assert kernel.image == kernel.dir / "vmlinuz"   # not a real bzImage: no vmlinux to boot
    assert list(kernel.dir.glob("*.deb"))

    marker = kernel.dir / "modules" / "marker"
    marker.write_text("kept while ready")
    prepare_kernel(kernel)
    assert marker.exists()

    (kernel.dir / "ready").write_text("0 an older module list\n")
    prepare_kernel(kernel)
    assert kernel.ready and not marker.exists() and kernel.module_order() == order


def test_a_package_without_an_essential_module_is_refused_and_its_deb_kept(tmp_path):
    kernel = _cached_kernel(tmp_path, _deb(tmp_path, drop="vcan"))
    with pytest.raises(Missing, match="lacks the modules vcan"):
        prepare_kernel(kernel)
    assert not kernel.ready and list(kernel.dir.glob("*.deb"))


def test_the_apt_lookup_is_remembered_until_the_lists_change(tmp_path):
    cache, lists = tmp_path / "cache", tmp_path / "lists"
    cache.mkdir()
    lists.mkdir()
    request = "linux-image-no-such-package-here"
    (cache / "apt-lookup.json").write_text(json.dumps({
        "lists": os.stat(lists).st_mtime_ns, "request": request, "package": request, "version": "7"}))
    k = resolve_kernel(cache, request, lists=lists)
    assert (k.package, k.version) == (request, "7")   # apt would not know it: the memo answered
    os.utime(lists, ns=(0, 0))
    with pytest.raises(Missing, match="none cached"):
        resolve_kernel(cache, request, lists=lists)


def test_when_apt_cannot_tell_the_newest_cached_kernel_is_used(tmp_path):
    cache = tmp_path / "cache"
    request = "linux-image-no-such-package-here"
    for i, version in enumerate(("1.0", "2.0", "0.5")):
        d = cache / f"{request}_{version}"
        d.mkdir(parents=True)
        (d / "ready").write_text(CACHE_STAMP)
        (d / f"{request}_{version}_amd64.deb").write_bytes(b"")
        os.utime(d, (1000 + i, 1000 + i))
    (cache / f"{request}_9.0").mkdir()   # not ready: never chosen
    k = resolve_kernel(cache, request, lists=tmp_path / "no-lists")
    assert (k.package, k.version) == (request, "0.5")


# ------------------------------------------------------------------ initramfs


def test_the_initramfs_is_a_newc_archive_with_init_busybox_and_modules_in_order(tmp_path):
    kdir = kernel_dir_with_modules(tmp_path, ["can", "can-raw", "vcan"])
    path = build_initramfs(kdir, static_busybox(tmp_path))
    packed = path.read_bytes()
    assert packed[:2] == b"\x1f\x8b" and struct.unpack_from("<I", packed, 4)[0] == 0   # gzip, mtime 0
    entries = {e.name: e for e in read_newc(gzip.decompress(packed))}
    init = entries["init"]
    assert init.data == INIT_SCRIPT.read_bytes() and init.mode == 0o100755
    assert init.data.startswith(b"#!/bin/busybox sh\n")
    assert entries["bin/busybox"].data == (tmp_path / "busybox").read_bytes()
    assert entries["bin/busybox"].mode == 0o100755
    assert entries["dev/console"].mode == 0o020600 and entries["dev/console"].rdev == (5, 1)
    assert entries["dev/null"].rdev == (1, 3)
    assert entries["lib/modules/order"].data == b"can\ncan-raw\nvcan\n"
    for m in ("can", "can-raw", "vcan"):
        assert entries[f"lib/modules/{m}.ko"].data == (kdir / "modules" / f"{m}.ko").read_bytes()
    for d in ("bin", "dev", "proc", "sys", "lib/modules", "tmp"):
        assert entries[d].mode == 0o040755
    assert all(e.uid == 0 and e.gid == 0 for e in entries.values())


def test_the_initramfs_is_reused_and_rebuilt_identically_or_for_a_new_init(tmp_path):
    kdir = kernel_dir_with_modules(tmp_path, ["can", "vcan"])
    busybox = static_busybox(tmp_path)
    first = build_initramfs(kdir, busybox)
    stat = first.stat()
    assert build_initramfs(kdir, busybox) == first and first.stat().st_mtime_ns == stat.st_mtime_ns
    data = first.read_bytes()
    first.unlink()
    assert build_initramfs(kdir, busybox).read_bytes() == data   # deterministic
    other_init = tmp_path / "init.sh"
    other_init.write_text(INIT_SCRIPT.read_text() + "# changed\n")
    second = build_initramfs(kdir, busybox, other_init)
    assert second != first and first.exists()   # the old one is kept for an hour


def test_the_init_script_parses():
    shell = shutil.which("busybox")
    cmd = [shell, "sh", "-n", str(INIT_SCRIPT)] if shell else ["sh", "-n", str(INIT_SCRIPT)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------ QEMU command line


def _guest(tmp_path: Path, **kw) -> qemu.Guest:
    return qemu.Guest(qemu="/usr/bin/qemu-system-x86_64", image=tmp_path / "vmlinux",
                      initrd=tmp_path / "initramfs.cpio.gz", out=tmp_path / "out", ctl=tmp_path / "ctl", **kw)


def _option_values(cmd: list[str], option: str) -> list[str]:
    return [cmd[i + 1] for i, c in enumerate(cmd) if c == option]


def test_the_qemu_command_line_emulates_and_shares_the_host_read_only(tmp_path):
    g = _guest(tmp_path, cpus=3, memory=1024)
    cmd = qemu.qemu_command(g)
    assert cmd[0] == g.qemu
    assert _option_values(cmd, "-accel") == ["tcg"] and "-enable-kvm" not in cmd
    assert _option_values(cmd, "-smp") == ["3"] and _option_values(cmd, "-m") == ["1024"]
    assert _option_values(cmd, "-kernel") == [str(g.image)] and _option_values(cmd, "-initrd") == [str(g.initrd)]
    assert _option_values(cmd, "-append") == ["console=ttyS0 quiet panic=-1 mitigations=off"]
    shares = {dict(kv.split("=", 1) for kv in v.split(",")[1:])["mount_tag"]: v
              for v in _option_values(cmd, "-virtfs")}
    assert "path=/," in shares["host"] and "readonly=on" in shares["host"]
    assert f"path={g.out}," in shares["out"] and "readonly" not in shares["out"]
    assert f"path={g.ctl}," in shares["ctl"]
    assert "-bios" not in cmd
    assert _option_values(cmd, "-chardev")[0] == f"file,id=console,path={g.ctl / 'console.log'}"


def test_output_goes_to_virtio_ports_or_ttys_keeping_the_tty_numbering(tmp_path):
    pipes = _guest(tmp_path)
    cmd = qemu.qemu_command(pipes)
    assert _option_values(cmd, "-serial") == ["chardev:console", "null"]
    ports = _option_values(cmd, "-device")
    assert "virtserialport,bus=vser.0,chardev=stdout,name=vcan-guest.stdout" in ports
    assert "virtserialport,bus=vser.0,chardev=stderr,name=vcan-guest.stderr" in ports
    assert f"socket,id=stdout,path={tmp_path / 'ctl' / 'stdout.sock'}" in _option_values(cmd, "-chardev")

    mixed = _guest(tmp_path, tty=(False, True))
    assert mixed.guest_devices() == {"stdout": "vcan-guest.stdout", "stderr": "/dev/ttyS2"}
    assert _option_values(qemu.qemu_command(mixed), "-serial") == ["chardev:console", "null", "chardev:stderr"]

    terminal = _guest(tmp_path, tty=(True, True), verbose=True, bios=Path("/usr/share/qemu/qboot.rom"))
    cmd = qemu.qemu_command(terminal)
    assert terminal.guest_devices() == {"stdout": "/dev/ttyS1", "stderr": "/dev/ttyS2"}
    assert _option_values(cmd, "-serial") == ["chardev:console", "chardev:stdout", "chardev:stderr"]
    assert not any(d.startswith("virtserialport") for d in _option_values(cmd, "-device"))
    assert _option_values(cmd, "-append") == ["console=ttyS0 panic=-1 mitigations=off"]
    assert cmd[cmd.index("-bios") + 1] == "/usr/share/qemu/qboot.rom"


# ------------------------------------------------------------------ environment, script, status


def test_the_guest_environment_passes_only_what_it_lists(tmp_path):
    host = {"PATH": "/p", "PYTHONPATH": "/work/x", "SECRET_TOKEN": "s", "TERM": "xterm", "HOME": "/root",
            "COPIED": "c"}
    env = qemu.guest_env(["A=1", "B=", "COPIED", "NOT_SET"], cwd="/work/x", out="/o", environ=host,
                         tty=(False, False), uid=1000)
    assert "SECRET_TOKEN" not in env and "NOT_SET" not in env
    assert env["PATH"] == "/p" and env["PYTHONPATH"] == "/work/x" and env["HOME"] == "/root"
    assert (env["A"], env["B"], env["COPIED"]) == ("1", "", "c")
    assert env["TERM"] == "dumb" and env["PYTHONUNBUFFERED"] == "1"
    assert (env["VCAN_GUEST"], env["VCAN_GUEST_OUT"], env["PWD"], env["TMPDIR"]) == ("1", "/o", "/work/x", "/tmp")
    assert env["HYPOTHESIS_STORAGE_DIRECTORY"] == "/tmp/.hypothesis"
    tty = qemu.guest_env([], cwd="/", out="/o", environ={"TERM": "xterm"}, tty=(True, True), uid=0)
    assert tty["TERM"] == "xterm" and "PYTHONUNBUFFERED" not in tty
    assert tty["HOME"] == "/root" and tty["PATH"] == qemu.DEFAULT_PATH
    for bad in ("1X=2", "=v", "A-B=1"):
        with pytest.raises(qemu.BadEnv, match="expected NAME=VALUE or NAME"):
            qemu.guest_env([bad], cwd="/", out="/o", environ={}, tty=(False, False), uid=0)


def _run_as_the_guest_does(script: str, ctl: Path) -> qemu.Status:
    """init.sh runs ``chroot /host /bin/sh -c "$RUN"`` and writes its status to /ctl/rc,
    then ``finished``; here the host is the root and ``ctl`` the share."""
    ctl.mkdir(exist_ok=True)
    subprocess.run(["/bin/sh", "-c", '/bin/sh -c "$1" </dev/null; echo "$?" >"$2/rc"; echo done >"$2/finished"',
                    "init", script, str(ctl)], timeout=30, check=True)
    return qemu.command_status(ctl)


def test_the_command_script_runs_in_the_directory_with_exactly_the_environment(tmp_path):
    odd = tmp_path / "a dir with 'quotes'"
    odd.mkdir()
    env = qemu.guest_env(["ODD=it's $HOME `x`"], cwd=str(odd), out=str(tmp_path), environ=os.environ,
                         tty=(False, False), uid=os.geteuid())
    cmd = ["sh", "-c", 'printf "%s|%s|%s|%s" "$PWD" "$ODD" "$VCAN_GUEST" "${SECRET-unset}"; exit 7']
    r = subprocess.run(["/bin/sh", "-c", qemu.run_script(str(odd), env, cmd)], capture_output=True, text=True,
                       timeout=30, env={**os.environ, "SECRET": "leaked"})
    assert r.returncode == 7
    assert r.stdout == f"{odd}|it's $HOME `x`|1|unset"


def test_exit_statuses_cross_as_the_shell_reports_them(tmp_path):
    env = {"PATH": os.environ["PATH"]}
    for i, (cmd, expected) in enumerate(((["sh", "-c", "exit 3"], 3), (["true"], 0),
                                         (["sh", "-c", "kill -TERM $$"], 128 + 15))):
        status = _run_as_the_guest_does(qemu.run_script(str(tmp_path), env, cmd), tmp_path / f"ctl{i}")
        assert status == (expected, None, False), cmd
    gone = _run_as_the_guest_does(qemu.run_script(str(tmp_path / "gone"), env, ["true"]), tmp_path / "ctl-gone")
    assert gone.code == EXIT_GUEST


def test_the_guest_reports_become_the_exit_status(tmp_path):
    ctl = tmp_path / "ctl"
    ctl.mkdir()
    nothing = qemu.command_status(ctl)
    assert nothing.code == EXIT_GUEST and nothing.guest_failed
    assert nothing.message == "the guest stopped before reporting the command's exit status"
    (ctl / "rc").write_text("3\n")
    status = qemu.command_status(ctl)
    assert status.code == 3 and "did not shut down cleanly" in status.message and not status.guest_failed
    (ctl / "finished").write_text("done\n")
    assert qemu.command_status(ctl) == (3, None, False)
    (ctl / "rc").write_text("143\n")
    assert qemu.command_status(ctl).code == 143
    (ctl / "rc").write_text("garbage\n")
    assert qemu.command_status(ctl).code == EXIT_GUEST
    (ctl / "error").write_text("cannot create vcan0\n")
    assert qemu.command_status(ctl) == (EXIT_GUEST, "the guest failed: cannot create vcan0", True)


def test_write_ctl_gives_init_its_settings_as_shell_variables(tmp_path):
    g = _guest(tmp_path, tty=(False, True))
    g.ctl.mkdir()
    qemu.write_ctl(g, cwd="/w", env={"PATH": "/bin"}, cmd=["true"], host_ip="/usr/sbin/ip", keep_tmp="",
                   rows=30, cols=100)
    r = subprocess.run(["/bin/sh", "-c", f'. "{g.ctl}/config" && echo "$OUT|$STDOUT|$STDERR|$HOST_9P_OPTS|$COLS"'],
                       capture_output=True, text=True, check=True)
    assert r.stdout.strip() == f"{g.out}|vcan-guest.stdout|/dev/ttyS2|{qemu.HOST_9P_OPTS}|100"
    assert (g.ctl / "run.sh").read_text() == qemu.run_script("/w", {"PATH": "/bin"}, ["true"])


def test_a_relay_copies_a_stream_until_the_guest_closes_it(tmp_path):
    path = str(tmp_path / "s.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(1)
    sink = io.BytesIO()
    relay = qemu.Relay(listener, sink)
    relay.start()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as guest:
        guest.connect(path)
        guest.sendall(b"line 1\n" + bytes(range(256)) * 1000)
    relay.join(10)
    listener.close()
    assert not relay.is_alive()
    assert sink.getvalue() == b"line 1\n" + bytes(range(256)) * 1000


def test_a_relay_gives_up_when_qemu_never_connects(tmp_path):
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(tmp_path / "s.sock"))
    listener.listen(1)
    relay = qemu.Relay(listener, io.BytesIO())
    relay.start()
    relay.give_up.set()
    relay.join(10)
    listener.close()
    assert not relay.is_alive()
