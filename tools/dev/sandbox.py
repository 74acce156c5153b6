"""Run a command under the system-call restrictions of ``systemd/roverd.service``, without systemd.

    python -m tools.dev.sandbox [--unit systemd/roverd.service] [--print] -- CMD ARGS...

Reads the unit's ``SystemCallFilter=``, ``SystemCallErrorNumber=``,
``SystemCallArchitectures=``, ``RestrictAddressFamilies=`` and
``MemoryDenyWriteExecute=`` lines, builds the seccomp filters systemd 252
would (groups expanded by ``systemd-analyze syscall-filter``), loads them
with libseccomp and ``exec``s the command, which inherits them:

- an allow list: the unit's groups and names in order, ``~`` entries removed;
  anything else fails with the unit's errno (default action);
- address families: ``socket()`` of a family not listed fails with
  EAFNOSUPPORT, as systemd does;
- W+X memory, as systemd 252's seccomp implementation does it: ``mmap`` with
  both PROT_WRITE and PROT_EXEC, ``mprotect``/``pkey_mprotect`` adding
  PROT_EXEC, ``shmat`` with SHM_EXEC fail with EPERM;
- ``no_new_privs`` (libseccomp sets it), the native architecture only.

What it does not emulate: the mount namespace (ProtectSystem=, ProcSubset=...),
devices, IP address lists, resource limits. It is how the unit's seccomp
lines were checked against numpy, mujoco, zenoh and the daemon itself
(``tests/test_systemd.py``). ``--print`` lists the allowed system calls.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import errno
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

UNIT = Path(__file__).resolve().parents[2] / "systemd/roverd.service"

SCMP_ACT_ALLOW = 0x7FFF0000
SCMP_CMP_EQ = 4
SCMP_CMP_GE = 5
SCMP_CMP_MASKED_EQ = 7
PROT_WRITE, PROT_EXEC = 0x2, 0x4
SHM_EXEC = 0o100000
AF_MAX = 46


def scmp_act_errno(code: int) -> int:
    return 0x00050000 | (code & 0xFFFF)


class _ArgCmp(ctypes.Structure):
    _fields_ = (
        ("arg", ctypes.c_uint),
        ("op", ctypes.c_int),
        ("datum_a", ctypes.c_uint64),
        ("datum_b", ctypes.c_uint64),
    )


@dataclass
class UnitFilter:
    """The seccomp-related settings of a unit file."""

    syscall_lines: list[str] = field(default_factory=list)
    errno_name: str = ""
    families: list[str] = field(default_factory=list)
    deny_write_execute: bool = False
    native_only: bool = False


def read_unit(path: Path) -> UnitFilter:
    unit = UnitFilter()
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";", "[")) or "=" not in line:
            continue
        key, value = (part.strip() for part in line.split("=", 1))
        if key == "SystemCallFilter":
            unit.syscall_lines.append(value)
        elif key == "SystemCallErrorNumber":
            unit.errno_name = value
        elif key == "RestrictAddressFamilies":
            unit.families += value.split()
        elif key == "MemoryDenyWriteExecute":
            unit.deny_write_execute = value in ("yes", "true", "1", "on")
        elif key == "SystemCallArchitectures":
            unit.native_only = value == "native"
    return unit


@cache
def expand_group(name: str) -> frozenset[str]:
    """The system calls of a ``@group``, nested groups included (systemd-analyze's list)."""
    out = subprocess.run(
        ["systemd-analyze", "syscall-filter", name],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    ).stdout
    calls: set[str] = set()
    for line in out.splitlines()[1:]:
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        calls |= expand_group(entry) if entry.startswith("@") else {entry}
    if not calls:
        raise ValueError(f"systemd-analyze knows no filter set {name}")
    return frozenset(calls)


def allowed_syscalls(lines: list[str]) -> set[str]:
    """systemd's rule: the first line makes it an allow list; later lines add, ``~`` ones remove."""
    allowed: set[str] = set()
    for value in lines:
        deny = value.startswith("~")
        for entry in value.lstrip("~").split():
            calls = expand_group(entry) if entry.startswith("@") else {entry}
            allowed = allowed - calls if deny else allowed | calls
    return allowed


class Seccomp:
    """The few libseccomp calls needed, through ctypes."""

    def __init__(self) -> None:
        name = ctypes.util.find_library("seccomp")
        if name is None:
            raise OSError("libseccomp not found")
        lib = ctypes.CDLL(name, use_errno=True)
        lib.seccomp_init.restype = ctypes.c_void_p
        lib.seccomp_init.argtypes = (ctypes.c_uint32,)
        lib.seccomp_rule_add_array.argtypes = (
            ctypes.c_void_p,
            ctypes.c_uint32,
            ctypes.c_int,
            ctypes.c_uint,
            ctypes.POINTER(_ArgCmp),
        )
        lib.seccomp_syscall_resolve_name.argtypes = (ctypes.c_char_p,)
        lib.seccomp_load.argtypes = (ctypes.c_void_p,)
        lib.seccomp_release.argtypes = (ctypes.c_void_p,)
        self.lib = lib

    def number(self, name: str) -> int:
        return int(self.lib.seccomp_syscall_resolve_name(name.encode()))

    def load(
        self, default: int, rules: list[tuple[int, str, list[tuple[int, int, int, int]]]]
    ) -> int:
        """One filter; returns how many rules named a call this architecture has."""
        ctx = self.lib.seccomp_init(default)
        if not ctx:
            raise OSError("seccomp_init failed")
        added = 0
        try:
            for action, name, cmps in rules:
                nr = self.number(name)
                if nr < 0:
                    continue  # not a system call on this architecture (e.g. arm_fadvise64_64)
                array = (_ArgCmp * max(1, len(cmps)))(*(_ArgCmp(*c) for c in cmps))
                rc = self.lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), array)
                if rc not in (0, -errno.EEXIST):
                    raise OSError(-rc, f"seccomp_rule_add {name}: {os.strerror(-rc)}")
                added += 1
            rc = self.lib.seccomp_load(ctx)
            if rc != 0:
                raise OSError(-rc, f"seccomp_load: {os.strerror(-rc)}")
        finally:
            self.lib.seccomp_release(ctx)
        return added


def family_numbers(names: list[str]) -> set[int]:
    return {int(getattr(socket, name)) for name in names}


def apply(unit: UnitFilter) -> None:
    """Load the filters; the allow list last, since it may not allow loading more."""
    sc = Seccomp()
    if unit.families:
        keep = family_numbers(unit.families)
        refuse = scmp_act_errno(errno.EAFNOSUPPORT)
        rules = [
            (refuse, "socket", [(0, SCMP_CMP_EQ, f, 0)]) for f in range(AF_MAX) if f not in keep
        ]
        rules.append((refuse, "socket", [(0, SCMP_CMP_GE, AF_MAX, 0)]))
        sc.load(SCMP_ACT_ALLOW, rules)
    if unit.deny_write_execute:
        wx = PROT_WRITE | PROT_EXEC
        eperm = scmp_act_errno(errno.EPERM)
        sc.load(
            SCMP_ACT_ALLOW,
            [
                (eperm, "mmap", [(2, SCMP_CMP_MASKED_EQ, wx, wx)]),
                (eperm, "mprotect", [(2, SCMP_CMP_MASKED_EQ, PROT_EXEC, PROT_EXEC)]),
                (eperm, "pkey_mprotect", [(2, SCMP_CMP_MASKED_EQ, PROT_EXEC, PROT_EXEC)]),
                (eperm, "shmat", [(2, SCMP_CMP_MASKED_EQ, SHM_EXEC, SHM_EXEC)]),
            ],
        )
    if unit.syscall_lines:
        code = getattr(errno, unit.errno_name) if unit.errno_name else errno.EPERM
        allowed = allowed_syscalls(unit.syscall_lines)
        sc.load(scmp_act_errno(code), [(SCMP_ACT_ALLOW, name, []) for name in sorted(allowed)])


def available() -> str:
    """'' when the host can run the emulation, else why not."""
    if shutil.which("systemd-analyze") is None:
        return "systemd-analyze not installed"
    if ctypes.util.find_library("seccomp") is None:
        return "libseccomp not installed"
    if not sys.platform.startswith("linux"):
        return "not Linux"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--unit", type=Path, default=UNIT)
    parser.add_argument("--print", action="store_true", help="list the allowed system calls")
    parser.add_argument("command", nargs="*")
    args = parser.parse_args(argv)
    unit = read_unit(args.unit)
    if args.print:
        print("\n".join(sorted(allowed_syscalls(unit.syscall_lines))))
        return 0
    if not args.command:
        parser.error("give a command after --")
    why = available()
    if why:
        print(f"sandbox: {why}", file=sys.stderr)
        return 2
    apply(unit)
    os.execvp(args.command[0], args.command)  # does not return


if __name__ == "__main__":
    sys.exit(main())
