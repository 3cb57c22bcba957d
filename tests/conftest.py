"""Suite-wide set-up.

Every test process gets its own ROS_DOMAIN_ID (claimed with a lock no other live
process holds, claim_domain_id) and localhost-only discovery, so parallel runs (and
other DDS traffic on the machine) never cross.  Under pytest-xdist (`make test` runs
`-n 2`) every worker is such a process: a worker claims its own id even though it
inherits the ROS_DOMAIN_ID that the controller process claimed (and set) before
starting it, so two tests in different workers never share a DDS domain.  A plain run
keeps a ROS_DOMAIN_ID set by the caller.  MuJoCo renders headless through EGL.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from helpers import REPO, Proc, jpeg_bomb, png_bomb

# ROS_DOMAIN_IDs a test run may claim (0-232 are valid with the default ports; the
# low ones are left to interactive use).
DOMAIN_IDS = range(10, 230)
DOMAIN_LOCK_DIR = Path(os.environ.get("UESF_DOMAIN_LOCK_DIR",
                                      Path(tempfile.gettempdir()) / "uesf_ros_domain_locks"))
_domain_lock = None     # the open, flock'ed lock file: held until this process exits


def claim_domain_id() -> int:
    """A ROS_DOMAIN_ID no other live test run holds: an exclusive flock on DIR/<id>.lock.

    The kernel drops the lock when the process ends, however it ends, so a
    crashed run never leaves an id taken.  Starts at a pid-dependent id to
    spread concurrent runs, then tries the rest of DOMAIN_IDS in turn.
    """
    import fcntl
    global _domain_lock
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(DOMAIN_IDS)
    first = os.getpid() % len(ids)
    for domain in ids[first:] + ids[:first]:
        fh = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _domain_lock = fh
        return domain
    raise RuntimeError(f"every ROS_DOMAIN_ID in {DOMAIN_IDS} is held by another test run "
                       f"(locks in {DOMAIN_LOCK_DIR})")


# pytest-xdist names each worker process in PYTEST_XDIST_WORKER (gw0, gw1, ...).
if "ROS_DOMAIN_ID" not in os.environ or "PYTEST_XDIST_WORKER" in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(claim_domain_id())
    os.environ["UESF_ROS_DOMAIN_OWNER"] = str(os.getpid())   # who holds the id's lock
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if "PYTEST_XDIST_WORKER" in os.environ:
    # Two workers share the cores: one torch (OpenMP) thread per process, the children included.
    # More threads oversubscribe the cores, and OpenMP threads spin-wait for a core (the runtime's
    # CPU_THREADS note); set before any test module imports torch.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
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


@pytest.fixture(scope="session")
def image_bombs() -> dict[str, bytes]:
    return {"png": png_bomb(), "jpeg": jpeg_bomb()}
