"""What a test leaves on the machine: the processes it started, the sockets its process tree
listens on, the network namespaces it made, and the temporary files and folders its code made.
conftest.py compares a snapshot taken before each multi-process test with one taken after, so that
no test hands its processes, ports, hosts or files to the tests that come after it."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tests.netns import NAMESPACE_PREFIX

_PROC = Path("/proc")
_TCP_LISTEN = "0A"
DEPENDENCY_CACHES = (".ses", "torchinductor_")
"""What dependencies keep in the temporary folder on purpose, one name each, reused by every
process: onnxruntime's telemetry session file (written as it is imported) and torch's compile
cache (the detector's training, through ultralytics)."""


@dataclass(frozen=True)
class Snapshot:
    processes: dict[int, str]
    """This process's descendants that still run (not zombies), by pid, with their command lines."""
    sockets: frozenset[str]
    """Listening TCP sockets and bound UDP sockets of this process and its descendants."""
    namespaces: frozenset[str]
    """Network namespaces of this test run (tests/netns.py), never another's."""
    temp_files: frozenset[str]
    """What the temporary folder holds: conftest.py gives each run a folder of its own."""

    def empty(self) -> bool:
        return not (self.processes or self.sockets or self.namespaces or self.temp_files)


def _stat(pid: int) -> tuple[str, int] | None:
    """A process's state letter and parent pid, or None once it is gone."""
    try:
        text = (_PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the command name in brackets may hold spaces
    return fields[0], int(fields[1])


def _descendants(root: int) -> dict[int, str]:
    children: dict[int, list[int]] = {}
    states: dict[int, str] = {}
    for entry in _PROC.iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            states[int(entry.name)] = stat[0]
            children.setdefault(stat[1], []).append(int(entry.name))
    found: dict[int, str] = {}
    todo = list(children.get(root, []))
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, []))
        if states[pid] == "Z":
            continue
        try:
            argv = (_PROC / str(pid) / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        found[pid] = " ".join(a.decode(errors="replace") for a in argv if a)
    return found


def _socket_inodes(pids: list[int]) -> set[str]:
    inodes = set()
    for pid in pids:
        try:
            fds = list((_PROC / str(pid) / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    return inodes


def _address(hex_address: str) -> str:
    host, port = hex_address.split(":")
    # IPv6 stays as the kernel writes it: enough to tell sockets apart
    ip = ".".join(str(b) for b in reversed(bytes.fromhex(host))) if len(host) == 8 else f"[{host}]"
    return f"{ip}:{int(port, 16)}"


def _sockets(pids: list[int]) -> frozenset[str]:
    inodes = _socket_inodes(pids)
    found = set()
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        try:
            lines = (_PROC / "net" / proto).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if inode in inodes and (proto.startswith("udp") or state == _TCP_LISTEN):
                found.add(f"{proto} {_address(local)}")
    return frozenset(found)


def _namespaces() -> frozenset[str]:
    if shutil.which("ip") is None:
        return frozenset()
    done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False)
    names = (line.split()[0] for line in done.stdout.splitlines() if line.strip())
    return frozenset(n for n in names if n.startswith(NAMESPACE_PREFIX))


def snapshot() -> Snapshot:
    me = os.getpid()
    processes = _descendants(me)
    temp = frozenset(
        str(p) for p in Path(tempfile.gettempdir()).iterdir() if not p.name.startswith(DEPENDENCY_CACHES)
    )
    return Snapshot(processes, _sockets([me, *processes]), _namespaces(), temp)


def left_behind(before: Snapshot, timeout_s: float) -> Snapshot:
    """What is there now and was not before, once it has had timeout_s to go away."""
    deadline = time.monotonic() + timeout_s
    while True:
        now = snapshot()
        new = Snapshot(
            {p: c for p, c in now.processes.items() if p not in before.processes},
            now.sockets - before.sockets,
            now.namespaces - before.namespaces,
            now.temp_files - before.temp_files,
        )
        if new.empty() or time.monotonic() > deadline:
            return new
        time.sleep(0.1)


def describe(left: Snapshot) -> str:
    lines = [f"process {pid}: {command}" for pid, command in sorted(left.processes.items())]
    lines += [f"socket {s}" for s in sorted(left.sockets)]
    lines += [f"network namespace {n}" for n in sorted(left.namespaces)]
    lines += [f"temporary file {t}" for t in sorted(left.temp_files)]
    return "\n".join(lines)


def clean_up(left: Snapshot) -> None:
    """Kill what a test left, so that the tests after it start clean whatever it did."""
    for pid in left.processes:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            continue
    for name in left.namespaces:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)
    for path in map(Path, left.temp_files):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
