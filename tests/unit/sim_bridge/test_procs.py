"""uesf_sim_bridge.ros.procs.ChildProcess, the one helper sim, demo, bench --ros and the tests
start children with: real processes, real signals."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from uesf_sim_bridge.ros.procs import ChildProcess

PY = sys.executable
# A child that says it is up, then waits; on SIGINT (KeyboardInterrupt: Python leaves SIGINT
# ignored when it starts ignored) it says so and exits 0, as a node's main() does.
GRACEFUL = ("import sys, time\nprint('ready', flush=True)\n"
            "try:\n    time.sleep(60)\n"
            "except KeyboardInterrupt:\n    print('clean stop', flush=True); sys.exit(0)\n")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigint_stops_a_child_cleanly_and_its_log_has_every_line(tmp_path):
    child = ChildProcess([PY, "-c", GRACEFUL], tmp_path / "node.log")
    assert child.name == "node"
    assert child.wait_for("ready", 30), child.output()
    assert child.running()
    assert child.stop() == 0
    assert child.output().splitlines() == ["ready", "clean stop"]
    assert child.stop() == 0                      # a second stop is harmless


def test_a_child_that_ignores_sigint_is_killed_after_the_timeout(tmp_path):
    stubborn = ("import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
                "print('ready', flush=True)\ntime.sleep(60)\n")
    child = ChildProcess([PY, "-c", stubborn], tmp_path / "stubborn.log", stop_timeout_s=0.5)
    assert child.wait_for("ready", 30), child.output()
    assert child.stop() == -signal.SIGKILL


def test_sigint_reaches_a_child_of_a_run_that_ignores_it(tmp_path):
    """A background job of a non-interactive shell starts with SIGINT ignored; its children
    would inherit that, and stop() would have to kill them."""
    script = tmp_path / "parent.py"
    script.write_text(
        "import signal, sys\nfrom uesf_sim_bridge.ros.procs import ChildProcess\n"
        f"child = ChildProcess([sys.executable, '-c', {GRACEFUL!r}], sys.argv[1], stop_timeout_s=10)\n"
        "assert child.wait_for('ready', 30), child.output()\nprint(child.stop())\n")
    res = subprocess.run([PY, str(script), str(tmp_path / "child.log")], capture_output=True, text=True,
                         timeout=60, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["0"]
    assert "clean stop" in (tmp_path / "child.log").read_text()


def test_signal_group_stop_leaves_no_grandchild(tmp_path):
    """With signal_group the child's process group goes, as `ros2 run`'s own child does."""
    parent = ("import subprocess, sys, time\n"
              "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
              "print('grandchild', p.pid, flush=True)\ntime.sleep(60)\n")
    child = ChildProcess([PY, "-c", parent], tmp_path / "wrapper.log", signal_group=True)
    assert child.wait_for("grandchild", 30), child.output()
    grandchild = int(child.output().split()[1])
    assert child.stop() == -signal.SIGINT
    deadline = time.monotonic() + 10
    while _alive(grandchild) and time.monotonic() < deadline:   # reaped by init once killed
        time.sleep(0.05)
    assert not _alive(grandchild)


def test_without_a_log_the_lines_are_kept_and_echoed(capfd):
    child = ChildProcess([PY, "-c", "print('one'); print('two')"], name="clip", echo=True)
    assert child.wait_for("two", 30)
    child.popen.wait(30)     # printing its last line is not exiting: a loaded CI took longer
    assert child.stop() == 0
    assert child.lines == ["one", "two"] and child.output() == "one\ntwo"
    assert capfd.readouterr().out.splitlines() == ["clip   | one", "clip   | two"]
