"""Fixtures for the driver tests: a franky-sim server (MuJoCo FR3, libfranka protocol) on a
loopback address, started as a subprocess and always stopped in teardown."""

from __future__ import annotations

import atexit
import os
import random
import socket
import subprocess
import sys
import time

import pytest

FRANKY_PORT = 1337
START_TIMEOUT_S = 40.0


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _loopback_host() -> str:
    """127.0.0.1 unless another franky-sim holds its port 1337; then another 127.x address
    (still loopback only)."""
    if _port_free("127.0.0.1", FRANKY_PORT) and _port_free("127.0.0.1", FRANKY_PORT + 1):
        return "127.0.0.1"
    rng = random.Random()
    for _ in range(50):
        h = f"127.0.{rng.randint(1, 254)}.{rng.randint(1, 254)}"
        if _port_free(h, FRANKY_PORT) and _port_free(h, FRANKY_PORT + 1):
            return h
    pytest.skip("no free loopback address for franky-sim's port 1337")


class FrankySimServer:
    """A running ``franky-sim -s mujoco --hostname HOST`` subprocess."""

    def __init__(self) -> None:
        pytest.importorskip("franky", reason="franky-control is not installed (pip install franky-control==2.0.0)")
        pytest.importorskip("franky_sim", reason="franky-sim is not installed (pip install franky-sim==1.0.4)")
        self.host = _loopback_host()
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from franky_sim.run_server import main; main()",
             "-s", "mujoco", "--hostname", self.host],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        )  # fmt: skip
        t0 = time.monotonic()
        while time.monotonic() - t0 < START_TIMEOUT_S:
            if self.proc.poll() is not None:
                out = self.proc.stdout.read().decode(errors="replace") if self.proc.stdout else ""
                raise RuntimeError(f"franky-sim exited with {self.proc.returncode}: {out[-2000:]}")
            try:
                socket.create_connection((self.host, FRANKY_PORT), timeout=0.2).close()
                # libfranka refuses a second client per session; that probe connection counts
                # as one, so give the server a moment to drop it
                time.sleep(0.3)
                return
            except OSError:
                time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"franky-sim did not listen on {self.host}:{FRANKY_PORT} within {START_TIMEOUT_S} s")

    def kill(self) -> None:
        """Kill the server abruptly (a lost connection)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if self.proc.stdout:
            self.proc.stdout.close()


@pytest.fixture(scope="module")
def franky_sim():
    server = FrankySimServer()
    atexit.register(server.stop)  # even if pytest is interrupted
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture()
def franky_sim_disposable():
    """A server of its own, for tests that kill it."""
    server = FrankySimServer()
    atexit.register(server.stop)
    try:
        yield server
    finally:
        server.stop()
