"""A franky-sim server (PyPI `franky-sim`: a simulated FR3 in MuJoCo speaking the libfranka protocol)
in a child process on a loopback address, so the Franka executor can be tried and tested with no robot.

Each server takes its own address 127.a.b.c (the protocol's ports are fixed: 1337 for the arm,
1338 for the gripper), so several can run side by side. `kill()` is what a crash or a pulled
cable looks like to the client; `freeze()` (SIGSTOP) is a robot that stops answering.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PORTS = (1337, 1338)
READY = "Connect to the server"


def free_loopback_address(rng: random.Random | None = None) -> str:
    """A 127.x.y.z address whose franky ports nobody holds."""
    rng = rng or random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        host = f"127.{rng.randrange(16, 250)}.{rng.randrange(1, 250)}.{rng.randrange(2, 250)}"
        if all(_free(host, port) for port in PORTS):
            return host
    raise RuntimeError("no free loopback address for franky-sim")


def _free(host: str, port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


class FrankySim:
    def __init__(self, host: str | None = None):
        self.host = host or free_loopback_address()
        self.proc: subprocess.Popen | None = None
        self._log = Path(tempfile.mkstemp(prefix="franky-sim-", suffix=".log")[1])

    def start(self, timeout: float = 30.0) -> "FrankySim":
        cmd = [sys.executable, "-c", "from franky_sim.run_server import main; main()", "--hostname", self.host, "-s", "mujoco"]
        with open(self._log, "w") as out:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if READY in self.log():
                return self
            if self.proc.poll() is not None:
                raise RuntimeError(f"franky-sim exited with {self.proc.returncode}:\n{self.log()[-2000:]}")
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"franky-sim did not start within {timeout:.0f} s:\n{self.log()[-2000:]}")

    def log(self) -> str:
        return self._log.read_text(errors="replace") if self._log.exists() else ""

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: the server vanishes mid-whatever, as a crashed controller or a pulled cable would."""
        if self.alive:
            self.proc.kill()
            self.proc.wait(5)

    def freeze(self) -> None:
        if self.alive:
            os.kill(self.proc.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        if self.alive:
            os.kill(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        if self.proc is not None:
            self.thaw()
            self.kill()
        self._log.unlink(missing_ok=True)

    def __enter__(self) -> "FrankySim":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
