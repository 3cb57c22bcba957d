"""release_freed_memory: the bridge hands freed heap pages back between episodes (bridge_core)."""
from __future__ import annotations

import platform

import pytest

from uesf_sim_bridge.ros.bridge_core import release_freed_memory


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS in /proc/self/status")


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_freed_heap_pages_go_back_to_the_system():
    # ~80 MB of 1 kB blocks (above pymalloc's 512 B: they come from malloc), every 64th kept, so
    # the freed ones sit between live ones where free() alone does not return the pages
    blocks = [bytearray(1024) for _ in range(80_000)]
    kept = blocks[::64]
    del blocks
    before = _rss_mb()
    assert release_freed_memory() is True
    after = _rss_mb()
    assert before - after > 40, f"RSS {before:.0f} -> {after:.0f} MB"
    assert len(kept) == 1250
