"""Shared test set-up: tests/ on sys.path (for reference_ivp), repo paths, /dev/shm left clean."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
sys.path.insert(0, str(TESTS))

# Fast DDS leaves its shared-memory files in /dev/shm when a process dies without
# closing them (the suite kills nodes on purpose). At the end, the ones this session
# made, that are ours and that no live process has open or mapped, are removed.
SHM = Path("/dev/shm")
_BEFORE = pytest.StashKey[set[str]]()


def _fastdds_files() -> set[str]:
    # Fast DDS 3 (Kilted) names them fastdds_*, Fast DDS 2 (Jazzy) fastrtps_*; semaphores get a sem. prefix.
    if not SHM.is_dir():
        return set()
    return {p.name for pattern in ("*fastdds_*", "*fastrtps_*") for p in SHM.glob(pattern)}


def _in_use() -> set[str]:
    """Names under /dev/shm that a live process has open or mapped."""
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target[len("/dev/shm/"):])
            for line in (proc / "maps").read_text().splitlines():
                i = line.find("/dev/shm/")
                if i >= 0:
                    used.add(line[i + len("/dev/shm/"):].removesuffix(" (deleted)"))
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return used


def pytest_sessionstart(session: pytest.Session) -> None:
    session.config.stash[_BEFORE] = _fastdds_files()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    before = session.config.stash.get(_BEFORE, set())
    made = _fastdds_files() - before
    if not made:
        return
    used = _in_use()
    for name in made - used:
        path = SHM / name
        try:
            if path.stat().st_uid == os.getuid():
                path.unlink()
        except OSError:
            pass

