"""The daemon's heap trimmer: glibc's malloc_trim, at most once per period."""

from __future__ import annotations

import platform

import pytest

from cpe_service.service import heap
from cpe_service.service.heap import HeapTrimmer


def test_trims_once_per_period():
    calls = []
    clock = [100.0]
    t = HeapTrimmer(period_s=10.0, trim=lambda pad: calls.append(pad) or 1, clock=lambda: clock[0])
    assert not t.maybe_trim(105.0)  # the first period has not passed since it was made
    assert t.maybe_trim(110.0) and calls == [0]
    assert not t.maybe_trim(115.0)
    assert t.maybe_trim(120.5) and calls == [0, 0]
    assert t.trims == 2 and t.last_s is not None and t.last_s >= 0.0


def test_without_malloc_trim_it_does_nothing(monkeypatch):
    monkeypatch.setattr(heap, "_libc_trim", lambda: None)  # musl, macOS: no malloc_trim
    t = HeapTrimmer(period_s=0.0)
    assert not t.available and not t.maybe_trim(1e9) and t.trims == 0


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_glibc_trim_gives_freed_blocks_back():
    blocks = [bytearray(64 * 1024) for _ in range(2000)]  # 125 MiB of heap blocks (under mmap's threshold)
    del blocks[::2]  # half of them freed, each between live ones: glibc keeps them resident
    before = _rss_mib()
    t = HeapTrimmer(period_s=0.0)
    assert t.available and t.maybe_trim()
    assert before - _rss_mib() > 30.0, (before, _rss_mib())  # about 60 MiB back to the system
    del blocks
