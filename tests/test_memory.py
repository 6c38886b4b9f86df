"""The allocator setting: a network's repeated forwards reuse freed memory instead of faulting it in."""

import subprocess
import sys

import pytest

FORWARDS = """
import resource, sys, torch
from gsc.memory import keep_freed_memory
from gsc.models.dit import ScoreNet
net = ScoreNet().eval()
x, t, parts = torch.randn(512, net.cfg.width), torch.rand(512), torch.zeros(512, dtype=torch.long)
if sys.argv[1] == "kept":
    assert keep_freed_memory()
with torch.inference_mode():
    net(x, t, parts)  # the first forward faults its memory in either way
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(4):
        net(x, t, parts)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def minor_faults(mode: str) -> int:
    done = subprocess.run([sys.executable, "-c", FORWARDS, mode], capture_output=True, text=True, timeout=120, check=True)
    return int(done.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_repeated_forwards_reuse_freed_memory_once_it_is_kept():
    plain, kept = minor_faults("plain"), minor_faults("kept")
    assert plain > 10_000  # each forward's large temporaries come fresh from the kernel
    assert kept < plain / 5
