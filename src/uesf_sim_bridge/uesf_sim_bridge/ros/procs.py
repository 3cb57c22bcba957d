"""One child-process helper for every `ros2 run` child: sim, demo, bench --ros, benchmarks, tests.

``ChildProcess(args, log)`` starts a command in its own session with stdout
and stderr combined, either into the file ``log`` or, with ``log=None``, into
lines kept in memory by a reader thread (``echo=True`` prints each as
``NAME | line``).  ``stop()`` sends SIGINT (an rclpy node's clean stop: its
last command is zero, a recorder closes its bag), waits ``stop_timeout_s``
and then SIGKILLs; it returns the exit code and may be called again.

``signal_group=True`` signals the child's whole process group rather than its
pid, and SIGKILLs the group once the child is gone: with a real ROS 2
install, ``ros2 run`` starts the node as a child of its own (that then gets
the SIGINT too) and nothing in the group outlives the stop.

Plain Python: no rclpy.  This module lives in uesf_sim_bridge, the lowest
package that starts nodes (``bench --ros``); uesf_bringup depends on
uesf_sim_bridge (package.xml), never the other way round.
"""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

# Wall seconds a child gets to exit after SIGINT before it is killed.
STOP_TIMEOUT_S = 15.0
# Wall seconds to reap a child after SIGKILL.
KILL_WAIT_S = 5.0
# Wall seconds to let the reader thread take the last lines of a piped child.
READER_JOIN_S = 2.0
# Lines of a child's output quoted in an error.
LOG_TAIL_LINES = 15
# How often wait_for looks at the output [s], and how long it waits by default.
POLL_S = 0.1
WAIT_TIMEOUT_S = 60.0
# Echoed lines start with the child's name padded to this width, so two children's lines align.
ECHO_NAME_WIDTH = 6

__all__ = ["ChildProcess", "KILL_WAIT_S", "LOG_TAIL_LINES", "STOP_TIMEOUT_S"]


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _preexec():
    """SIGINT back at its default in the child, where this process ignores it.

    stop() sends SIGINT, but a process started as a background job of a
    non-interactive shell inherits SIGINT ignored (POSIX), and exec keeps an
    ignored signal ignored.  Only then is preexec_fn used: elsewhere exec
    resets handled signals to the default anyway, and a fork without
    preexec_fn stays safe beside rclpy's DDS threads.
    """
    return _sigint_default if signal.getsignal(signal.SIGINT) is signal.SIG_IGN else None


class ChildProcess:
    """A child in its own session, its output in a log file or in memory.

    args: the command line.  log: the file for stdout + stderr; None keeps
    the lines in memory (``lines``).  name: for messages (default: the log's
    stem, else the executable's name).  env: the child's whole environment
    (None: this process's).  echo: print each line as ``NAME | line`` (with
    log=None only).  signal_group: signal the process group (see the module).
    """

    def __init__(self, args: Sequence[str], log: Path | None = None, *, name: str | None = None,
                 env: dict | None = None, echo: bool = False, signal_group: bool = False,
                 stop_timeout_s: float = STOP_TIMEOUT_S):
        if echo and log is not None:
            raise ValueError("echo prints the lines of a child without a log file: give log=None")
        self.args = [str(a) for a in args]
        self.log = Path(log) if log is not None else None
        self.name = name or (self.log.stem if self.log is not None else Path(self.args[0]).name)
        self.echo, self.signal_group, self.stop_timeout_s = echo, signal_group, stop_timeout_s
        self._lines: list[str] = []
        self._fh = open(self.log, "wb") if self.log is not None else None
        self.popen = subprocess.Popen(
            self.args, stdout=self._fh if self._fh is not None else subprocess.PIPE,
            stderr=subprocess.STDOUT, env=env, start_new_session=True, preexec_fn=_preexec(),
            **({} if self._fh is not None else {"text": True, "bufsize": 1}))
        self._reader = None
        if self._fh is None:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            line = line.rstrip("\n")
            self._lines.append(line)
            if self.echo:
                print(f"{self.name:<{ECHO_NAME_WIDTH}} | {line}", flush=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def running(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        """Everything the child wrote so far."""
        if self._fh is None:
            return "\n".join(list(self._lines))
        if not self._fh.closed:
            self._fh.flush()
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    @property
    def lines(self) -> list[str]:
        return list(self._lines) if self._fh is None else self.output().splitlines()

    def tail(self, n: int = LOG_TAIL_LINES) -> str:
        """The last n lines, indented for an error message."""
        lines = self.output().rstrip().splitlines()[-n:]
        return "\n".join("    " + line for line in lines) if lines else "    (no output)"

    def wait_for(self, text: str, timeout: float = WAIT_TIMEOUT_S,
                 alive: Callable[[], bool] | None = None) -> bool:
        """True once ``text`` is in the output; False when the child exits without it, when
        ``alive()`` turns false, or after ``timeout`` wall seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.popen.poll() is not None:
                return text in self.output()
            if alive is not None and not alive():
                return False
            time.sleep(POLL_S)
        return False

    def stop(self, sig: int = signal.SIGINT, timeout: float | None = None) -> int | None:
        """Send ``sig``, wait, SIGKILL what is left; the exit code."""
        timeout = self.stop_timeout_s if timeout is None else timeout
        if self.popen.poll() is None:
            try:
                self._signal(sig)
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.popen.wait(KILL_WAIT_S)
            except ProcessLookupError:      # gone between poll and signal
                pass
        if self.signal_group:               # whatever the child left in its group
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if self._fh is not None:
            self._fh.close()
        if self._reader is not None:
            self._reader.join(READER_JOIN_S)
        return self.popen.returncode

    def _signal(self, sig: int) -> None:
        if self.signal_group:
            os.killpg(self.popen.pid, sig)
        else:
            self.popen.send_signal(sig)
