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

The executor is rclpy's SingleThreadedExecutor unless the node asks for another
through an ``executor_kind`` attribute (``EXECUTOR_KINDS``): ``events`` is
rclpy's EventsExecutor (``rclpy.experimental``, in Jazzy since rclpy 7.1.4),
where the installed rclpy has it; where it does not, the node runs on the
SingleThreadedExecutor and says so once.  rclpy 7.1.6's EventsExecutor does not
call subscription callbacks that take a MessageInfo (spin_once raises
SystemError), so a node asking for it must use one-argument callbacks.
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
EXECUTOR_SINGLE_THREADED = "single_threaded"
EXECUTOR_EVENTS = "events"
EXECUTOR_KINDS = (EXECUTOR_SINGLE_THREADED, EXECUTOR_EVENTS)


class StartupError(Exception):
    """A bad parameter or checkpoint: printed as one line, exit code 2."""


class ShutdownRequested(BaseException):
    """Raised by our SIGINT/SIGTERM handler so that the finally path runs.

    A BaseException (like KeyboardInterrupt) so that no ``except Exception``
    in a callback swallows it.
    """


class SignalState:
    """What our SIGINT/SIGTERM handler saw, and whether it raises."""

    def __init__(self):
        self.requested: str | None = None      # the signal's name, once one came
        # False while an executor whose callbacks run under C++ frames spins (run()).
        self.raise_now = True


def install_signal_handlers() -> SignalState:
    """SIGINT and SIGTERM (once) note the signal and raise ShutdownRequested in the main
    thread while ``raise_now``; the state returned says which came."""
    state = SignalState()

    def handler(signum, _frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # a second signal must not cut the stop short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        state.requested = signal.Signals(signum).name
        if state.raise_now:
            raise ShutdownRequested(state.requested)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return state


def events_executor_class():
    """rclpy's EventsExecutor factory, or None where the installed rclpy has none."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return None
    return EventsExecutor


def make_executor(kind: str, context=None, log=None):
    """An executor of ``kind`` (EXECUTOR_KINDS); events falls back to single-threaded,
    with one line through ``log``, where rclpy has no EventsExecutor."""
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTOR_KINDS)}, got {kind!r}")
    if kind == EXECUTOR_EVENTS:
        events = events_executor_class()
        if events is not None:
            return events(context=context)
        if log is not None:
            log("rclpy has no EventsExecutor (rclpy.experimental, Jazzy rclpy >= 7.1.4): "
                "spinning on the SingleThreadedExecutor")
    return SingleThreadedExecutor(context=context)


def run(args, make_node: Callable[[], object], node_name: str) -> int:
    """Build the node, spin it until shutdown, publish its stop last; the exit code."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = install_signal_handlers()
    node = None
    try:
        node = make_node()
        executor = make_executor(getattr(node, "executor_kind", EXECUTOR_SINGLE_THREADED),
                                 log=node.get_logger().warn)
        executor.add_node(node)
        # The EventsExecutor calls every callback from C++, where the handler's exception
        # can come out as a RuntimeError (below): with it the handler only notes the
        # signal, and the loop ends after the event in hand.
        signals.raise_now = isinstance(executor, SingleThreadedExecutor)
        while rclpy.ok() and signals.requested is None:
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except StartupError as exc:
        print(f"[{node_name}] start-up failed: {exc}", file=sys.stderr, flush=True)
        return EXIT_STARTUP_ERROR
    except (ShutdownRequested, KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A signal landing while pybind11 builds a Python message (rclpy's take) surfaces
        # as "RuntimeError: Unable to convert call argument '0' to Python object", not as
        # ShutdownRequested (seen on both executors); with a signal noted it is the stop.
        if signals.requested is None:
            raise
    finally:
        if node is not None:
            try:
                node.publish_stop()
            except ShutdownRequested:
                pass
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
