"""The entry point both command nodes share (policy, collision monitor).

A node that commands the base must publish zero last, on SIGINT and SIGTERM
too (ros-interfaces.md, "Safety").  rclpy's own signal handlers shut the
context down first, and a shut-down context can no longer publish, so these
nodes install their own: the signal raises ``ShutdownRequested`` in the main
thread, ``run`` publishes the stop in its ``finally`` and then shuts down.

    def main(args=None) -> int:
        return run(args, MyNode, NODE_NAME)      # MyNode has publish_stop()

A ``StartupError`` raised while the node is built is one line on stderr and
exit code 2 (a bad parameter or checkpoint).
"""
from __future__ import annotations

import signal
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

EXIT_STARTUP_ERROR = 2   # a bad parameter or checkpoint
SPIN_PERIOD_S = 0.1      # the executor's wait, so a signal is handled within this


class StartupError(Exception):
    """A bad parameter or checkpoint: printed as one line, exit code 2."""


class ShutdownRequested(BaseException):
    """Raised by our SIGINT/SIGTERM handler so that the finally path runs.

    A BaseException (like KeyboardInterrupt) so that no ``except Exception``
    in a callback swallows it.
    """


def install_signal_handlers() -> None:
    """SIGINT and SIGTERM raise ShutdownRequested (once) in the main thread."""
    def handler(signum, _frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # a second signal must not cut the stop short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise ShutdownRequested(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run(args, make_node: Callable[[], object], node_name: str) -> int:
    """Build the node, spin it until shutdown, publish its stop last; the exit code."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    install_signal_handlers()
    node = None
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except StartupError as exc:
        print(f"[{node_name}] start-up failed: {exc}", file=sys.stderr, flush=True)
        return EXIT_STARTUP_ERROR
    except (ShutdownRequested, KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.publish_stop()
            except ShutdownRequested:
                pass
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
