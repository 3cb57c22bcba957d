"""Suite-wide set-up.

Every test run gets its own ROS_DOMAIN_ID and localhost-only discovery, so
parallel runs (and other DDS traffic on the machine) never cross.  MuJoCo
renders headless through EGL.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def ros2_cmd() -> str:
    """The `ros2` on PATH once ros2_ws/install/setup.bash is sourced."""
    exe = shutil.which("ros2")
    if exe is None:
        pytest.fail("ros2 not on PATH: run the suite through `make test` "
                    "(it sources ros2_ws/install/setup.bash)")
    return exe


@pytest.fixture
def rclpy_node():
    """An rclpy context + node for the test side of a DDS conversation."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f"uesf_test_{os.getpid()}", context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


class Proc:
    """A child process with its combined output captured to a file."""

    def __init__(self, args: list[str], log: Path, env: dict | None = None):
        self.log_path = log
        self._fh = open(log, "wb")
        self.popen = subprocess.Popen(
            args, stdout=self._fh, stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})}, start_new_session=True)

    def output(self) -> str:
        self._fh.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for(self, text: str, timeout: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.popen.poll() is not None:
                return text in self.output()
            time.sleep(0.1)
        return False

    def stop(self, sig=None, timeout: float = 15.0) -> int:
        import signal
        if self.popen.poll() is None:
            self.popen.send_signal(sig or signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        self._fh.close()
        return self.popen.returncode


@pytest.fixture
def spawn(tmp_path):
    """spawn(args, name) -> Proc; every process is stopped at teardown."""
    procs: list[Proc] = []

    def _spawn(args: list[str], name: str = "proc", env: dict | None = None) -> Proc:
        p = Proc(args, tmp_path / f"{name}.log", env)
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()


PYTHON = sys.executable


@pytest.fixture
def full_disk(tmp_path):
    """factory(size) -> a fresh tmpfs of `size` (e.g. '2m'): a disk that really fills up (ENOSPC).

    Needs root (mount); elsewhere the test is skipped with the reason.
    """
    mounts: list[Path] = []

    def _make(size: str = "2m") -> Path:
        mnt = tmp_path / f"tmpfs{len(mounts)}"
        mnt.mkdir()
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                             capture_output=True, text=True)
        if res.returncode != 0:
            pytest.skip(f"cannot mount a {size} tmpfs here ({res.stderr.strip()}): needs root")
        mounts.append(mnt)
        return mnt

    yield _make
    for mnt in mounts:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
