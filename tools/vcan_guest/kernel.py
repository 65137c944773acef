"""Debian's kernel for the guest: which package, its download, extraction and cache,
and the kernel modules the guest loads, with their dependencies.

The cache is one directory per package version, ``<cache>/<package>_<version>/``:
the ``.deb``, ``vmlinuz`` (and ``vmlinux``, the same kernel uncompressed, when QEMU
can boot it directly), ``modules/`` (the chosen modules, uncompressed, and
``order``, the order to load them in), ``meta.json`` and ``ready``. ``ready`` holds
:data:`CACHE_STAMP`; a directory with another stamp is rebuilt from its ``.deb``
without a new download.
"""

from __future__ import annotations

import fcntl
import gzip
import json
import lzma
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from . import PROG, Missing, log
from .elf import extract_vmlinux, modinfo_depends

KERNEL_METAPACKAGE = "linux-image-amd64"
APT_LISTS = Path("/var/lib/apt/lists")

# Modules the guest loads, in this order. Their own dependencies are loaded first;
# names that are built into the kernel, or absent from this kernel version, are skipped.
GUEST_MODULES = (
    "virtio_ring", "virtio", "virtio_pci_legacy_dev", "virtio_pci_modern_dev",
    "virtio_pci", "virtio_console", "netfs", "fscache", "9pnet", "9pnet_virtio", "9p",
    "can", "can-raw", "can-dev", "vcan",
)
# Without these the guest cannot work at all.
ESSENTIAL_MODULES = ("virtio_pci", "virtio_console", "9pnet_virtio", "9p", "can", "can-raw", "vcan")

# Written to <cache>/<kernel>/ready; another stamp makes the modules (not the .deb)
# be extracted again.
CACHE_STAMP = "1 " + " ".join(GUEST_MODULES)


def modname(filename: str) -> str:
    """The kernel's name for a module file: ``can-raw.ko.xz`` -> ``can_raw``."""
    return filename.rsplit("/", 1)[-1].split(".ko")[0].replace("-", "_")


def parse_modules_dep(text: str) -> dict[str, list[str]]:
    """depmod's modules.dep (``kernel/net/can/can-raw.ko: kernel/net/can/can.ko``)
    as {module name: the names of the modules it needs}."""
    deps: dict[str, list[str]] = {}
    for line in text.splitlines():
        path, sep, needs = line.partition(":")
        if sep:
            deps[modname(path.strip())] = [modname(p) for p in needs.split()]
    return deps


def read_module(path: Path) -> bytes:
    """A kernel module's ELF bytes, decompressing ``.ko.xz``, ``.ko.gz`` and ``.ko.zst``.

    Raises:
        Missing: a ``.ko.zst`` module and no ``zstd`` to decompress it.
    """
    name = path.name
    if name.endswith(".ko"):
        return path.read_bytes()
    if name.endswith(".ko.xz"):
        return lzma.decompress(path.read_bytes())
    if name.endswith(".ko.gz"):
        return gzip.decompress(path.read_bytes())
    if name.endswith(".ko.zst"):
        if not shutil.which("zstd"):
            raise Missing(f"{path.name} is zstd-compressed: apt-get install zstd")
        return subprocess.run(["zstd", "-dc", str(path)], check=True, stdout=subprocess.PIPE).stdout
    raise ValueError(f"not a kernel module: {path}")


@dataclass
class ModuleTree:
    """The modules of one kernel release (``lib/modules/<release>``): their files by
    name, the names built into the kernel, and who needs whom.

    Dependencies come from modules.dep when the tree has one. Debian's kernel
    packages do not ship it (the package's postinst runs depmod), so otherwise they
    come from each module's own .modinfo ``depends=``, which is what depmod records.
    """

    files: dict[str, Path]
    builtin: frozenset[str]
    modules_dep: dict[str, list[str]] | None
    _data: dict[str, bytes] = field(default_factory=dict, repr=False)

    @classmethod
    def scan(cls, release_dir: Path) -> ModuleTree:
        files = {modname(p.name): p for p in sorted((release_dir / "kernel").rglob("*.ko*"))}
        builtin_file = release_dir / "modules.builtin"
        builtin = frozenset(modname(line) for line in builtin_file.read_text().split()) \
            if builtin_file.is_file() else frozenset()
        dep_file = release_dir / "modules.dep"
        modules_dep = parse_modules_dep(dep_file.read_text()) if dep_file.is_file() else None
        return cls(files, builtin, modules_dep)

    def data(self, name: str) -> bytes:
        if name not in self._data:
            self._data[name] = read_module(self.files[name])
        return self._data[name]

    def depends(self, name: str) -> list[str]:
        if self.modules_dep is not None:
            return self.modules_dep.get(name, [])
        return [modname(d) for d in modinfo_depends(self.data(name))]


def select_modules(tree: ModuleTree, wanted: tuple[str, ...] | list[str]) -> tuple[list[str], dict[str, str]]:
    """The modules to load for ``wanted``, each after those it needs.

    Returns (module names in load order, {name: "built-in" or "absent"} for the
    wanted or needed names that have no module file). A dependency cycle (which
    depmod would reject) is broken where it closes.
    """
    order: list[str] = []
    notes: dict[str, str] = {}

    def visit(name: str, stack: tuple[str, ...]) -> None:
        key = modname(name)
        if key in order or key in notes or key in stack:
            return
        if key not in tree.files:
            notes[key] = "built-in" if key in tree.builtin else "absent"
            return
        for dep in tree.depends(key):
            visit(dep, (*stack, key))
        order.append(key)

    for m in wanted:
        visit(m, ())
    return order, notes


class Kernel:
    """A Debian kernel package and its cache directory."""

    def __init__(self, package: str, version: str, cache: Path) -> None:
        self.package = package
        self.version = version
        self.dir = cache / f"{package}_{version}"

    @property
    def ready(self) -> bool:
        """Extracted, and for the current module list (else re-extract from the .deb)."""
        try:
            return (self.dir / "ready").read_text().strip() == CACHE_STAMP
        except OSError:
            return False

    @property
    def image(self) -> Path:
        """The uncompressed vmlinux (PVH boot) if there is one, else the bzImage.
        ``VCAN_GUEST_BZIMAGE=1`` picks the bzImage."""
        vmlinux = self.dir / "vmlinux"
        if vmlinux.is_file() and not os.environ.get("VCAN_GUEST_BZIMAGE"):
            return vmlinux
        return self.dir / "vmlinuz"

    def module_order(self) -> list[str]:
        """The module files (``modules/<name>.ko``) in load order."""
        return (self.dir / "modules" / "order").read_text().split()


def _apt(*args: str) -> str:
    r = subprocess.run(list(args), capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise Missing(f"{' '.join(args)} failed: {r.stderr.strip() or r.returncode}")
    return r.stdout


def apt_lookup(package: str | None) -> tuple[str, str]:
    """(kernel package, version) as apt sees it now: ``package``, or the one
    linux-image-amd64 depends on.

    Raises:
        Missing: no apt-cache, or apt knows no such package (run apt-get update).
    """
    if not shutil.which("apt-cache"):
        raise Missing("apt-cache not found (this needs a Debian host)")
    if package is None:
        # "Depends: linux-image-6.1.0-58-amd64 (= 6.1.194-1)"
        show = _apt("apt-cache", "show", "--no-all-versions", KERNEL_METAPACKAGE)
        for line in show.splitlines():
            if line.startswith("Depends:"):
                for dep in line.split(":", 1)[1].split(","):
                    words = dep.split("|")[0].split()
                    if words and words[0].startswith("linux-image-"):
                        if len(words) == 3 and words[1] == "(=":
                            return words[0], words[2].rstrip(")")
                        package = words[0]
                        break
        if package is None:
            raise Missing(f"apt knows no {KERNEL_METAPACKAGE}: run apt-get update")
    show = _apt("apt-cache", "show", "--no-all-versions", package)
    for line in show.splitlines():
        if line.startswith("Version:"):
            return package, line.split(":", 1)[1].strip()
    raise Missing(f"apt knows no version of {package}: run apt-get update")


def resolve_kernel(cache: Path, package: str | None, lists: Path = APT_LISTS) -> Kernel:
    """Which kernel to use: ``package``, or the one linux-image-amd64 depends on.

    The answer is remembered in ``<cache>/apt-lookup.json`` until apt's package lists
    (``lists``) change, which saves the apt-cache calls (about half a second) on each
    run. When apt cannot tell, the newest cached kernel (of ``package``, if given) is
    used, with a warning.

    Raises:
        Missing: apt cannot tell and nothing suitable is cached.
    """
    memo = cache / "apt-lookup.json"
    try:
        lists_mtime: int | None = os.stat(lists).st_mtime_ns
    except OSError:
        lists_mtime = None
    try:
        m = json.loads(memo.read_text())
        if lists_mtime is not None and m["lists"] == lists_mtime and m["request"] == package:
            return Kernel(m["package"], m["version"], cache)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    try:
        pkg, ver = apt_lookup(package)
    except Missing as why:
        cached = sorted((p for p in cache.glob("linux-image-*_*")
                         if (p / "ready").is_file() and any(p.glob("*.deb"))
                         and (package is None or p.name.startswith(package + "_"))),
                        key=lambda p: p.stat().st_mtime)
        if not cached:
            raise Missing(f"no kernel package available and none cached ({why}); "
                          f"apt-get update, then {PROG} --prepare") from why
        pkg, _, ver = cached[-1].name.partition("_")
        log(f"warning: {why}; using the cached {pkg} {ver}")
        return Kernel(pkg, ver, cache)
    try:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = memo.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"lists": lists_mtime, "request": package, "package": pkg, "version": ver}))
        tmp.rename(memo)
    except OSError:
        pass  # a read-only cache only costs the lookup next time
    return Kernel(pkg, ver, cache)


def _download(kernel: Kernel, work: Path) -> Path:
    """The package's .deb: the one an earlier run left in the cache directory, else
    one fetched into ``work`` with apt-get download.

    Raises:
        Missing: no apt-get, or the download failed.
    """
    debs = list(kernel.dir.glob(f"{kernel.package}_*.deb"))
    if len(debs) == 1:
        return debs[0]
    if not shutil.which("apt-get"):
        raise Missing("apt-get not found: apt-get install apt")
    log(f"downloading {kernel.package} {kernel.version}")
    cmd = ["apt-get", "download", "-q", f"{kernel.package}={kernel.version}"]
    if os.geteuid() == 0:  # else apt warns that it cannot sandbox as _apt
        cmd[1:1] = ["-o", "APT::Sandbox::User=root"]
    r = subprocess.run(cmd, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
    if r.returncode != 0:
        raise Missing(f"cannot download {kernel.package}={kernel.version} "
                      f"({r.stderr.strip()}); run apt-get update")
    debs = list(work.glob("*.deb"))
    if len(debs) != 1:
        raise Missing(f"no {kernel.package} .deb after apt-get download")
    return debs[0]


def extract(deb: Path, out: Path, scratch: Path) -> dict[str, object]:
    """Fill the cache directory ``out`` from a kernel ``.deb`` (unpacked in ``scratch``):
    vmlinuz, vmlinux when bootable, the guest's modules with their load order, and
    meta.json (returned).

    Raises:
        Missing: no dpkg-deb; the package has no single kernel and module tree, or
            lacks an essential module.
    """
    if not shutil.which("dpkg-deb"):
        raise Missing("dpkg-deb not found: apt-get install dpkg")
    subprocess.run(["dpkg-deb", "-x", str(deb), str(scratch)], check=True)
    vmlinuz = sorted((scratch / "boot").glob("vmlinuz-*"))
    releases = sorted(p for d in ("lib/modules", "usr/lib/modules")  # merged /usr
                      if (scratch / d).is_dir() for p in (scratch / d).iterdir())
    if len(vmlinuz) != 1 or len(releases) != 1:
        raise Missing(f"{deb.name} has no single vmlinuz and module tree")
    tree = ModuleTree.scan(releases[0])
    order, notes = select_modules(tree, GUEST_MODULES)
    lost = [m for m in ESSENTIAL_MODULES if notes.get(modname(m)) == "absent"]
    if lost:
        raise Missing(f"{deb.name} lacks the modules {', '.join(lost)}")
    (out / "modules").mkdir(parents=True)
    shutil.copy(vmlinuz[0], out / "vmlinuz")
    vmlinux = extract_vmlinux(vmlinuz[0].read_bytes())
    if vmlinux is not None:
        (out / "vmlinux").write_bytes(vmlinux)
    files = []
    for name in order:
        stem = tree.files[name].name.split(".ko")[0]   # the file's own spelling: can-raw
        (out / "modules" / f"{stem}.ko").write_bytes(tree.data(name))
        files.append(stem)
    (out / "modules" / "order").write_text("".join(f"{m}\n" for m in files))
    control = subprocess.run(["dpkg-deb", "-f", str(deb), "Package", "Version"], check=True,
                             stdout=subprocess.PIPE, text=True).stdout
    fields = dict(line.split(": ", 1) for line in control.splitlines() if ": " in line)
    meta: dict[str, object] = {"package": fields.get("Package"), "version": fields.get("Version"),
                               "kernel_release": releases[0].name, "modules": files,
                               "skipped": notes, "dependencies_from":
                                   "modules.dep" if tree.modules_dep is not None else ".modinfo"}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def prepare_kernel(kernel: Kernel) -> None:
    """Make the kernel's cache directory ready: download the .deb (once), extract.

    Concurrent runs wait on a lock in the cache; the directory appears whole (it is
    built aside and renamed).

    Raises:
        Missing: a tool or the package is missing (see extract and apt-get download).
    """
    if kernel.ready:
        return
    kernel.dir.parent.mkdir(parents=True, exist_ok=True)
    with open(kernel.dir.parent / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if kernel.ready:  # another run built it while we waited
            return
        work = Path(tempfile.mkdtemp(prefix=".build-", dir=kernel.dir.parent))
        try:
            deb = _download(kernel, work)
            log(f"extracting {deb.name}")
            out = work / "cache"
            meta = extract(deb, out, work / "root")
            shutil.move(str(deb), out / deb.name)
            (out / "ready").write_text(CACHE_STAMP + "\n")
            if kernel.dir.exists():
                shutil.rmtree(kernel.dir)
            out.rename(kernel.dir)
            log(f"cached {kernel.dir} ({meta['kernel_release']}; modules: {' '.join(meta['modules'])})")  # type: ignore[arg-type]
        finally:
            shutil.rmtree(work, ignore_errors=True)
