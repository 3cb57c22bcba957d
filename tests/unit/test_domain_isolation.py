"""The suite's DDS isolation (tests/conftest.py): the ROS_DOMAIN_ID a test process runs in is
one whose lock that very process holds, in a plain run and in every pytest-xdist worker."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import DOMAIN_LOCK_DIR


def test_this_process_holds_the_lock_of_its_ros_domain():
    owner = os.environ.get("UESF_ROS_DOMAIN_OWNER")
    if "PYTEST_XDIST_WORKER" not in os.environ and owner is None:
        pytest.skip("a plain run in a ROS_DOMAIN_ID the caller set: not claimed by the suite")
    # An xdist worker inherits the controller's ROS_DOMAIN_ID and owner: it must have claimed its own.
    assert owner == str(os.getpid()), (
        f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']} was claimed by process {owner}, not by this "
        f"test process {os.getpid()}: another process (an xdist worker beside this one) may share it")
    lock = DOMAIN_LOCK_DIR / f"{os.environ['ROS_DOMAIN_ID']}.lock"
    probe = ("import fcntl, sys\n"
             "fh = open(sys.argv[1], 'a')\n"
             "try:\n"
             "    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
             "except OSError:\n"
             "    sys.exit(3)\n")
    res = subprocess.run([sys.executable, "-c", probe, str(lock)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 3, f"another process could lock {lock}: {res.stderr}"
