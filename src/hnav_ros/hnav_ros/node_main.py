"""The ``main()`` every node module shares: init, spin one node, one-line errors, clean shutdown.

A node process spins rclpy's EventsExecutor: in the lockstep loop between node processes it steps about
1.7x as fast as the SingleThreadedExecutor, which rebuilds its wait set from every entity of the node on
each message (``benchmarks/multi_robot.py``). ``EventsExecutor.spin()`` of this rclpy holds the GIL and
busy-spins (measured: a node with no entities at 100% of a core, its Python signal handlers never run),
so the node spins ``spin_once`` with a timeout in a loop instead (idle: about 1% of a core). rclpy
installs no signal handler here: SIGINT and SIGTERM are :class:`hnav_ros.stop_signals.StopSignals`,
which stop the loop between two ``spin_once`` calls (a ``KeyboardInterrupt`` inside a callback of the
C++ executor aborts the process, and Fast DDS then leaves its shared memory in /dev/shm), and the node
is shut down in order: executor, node, context. A second stop signal (Ctrl-C reaches a node from the
terminal and again from the runner) does not interrupt that shutdown.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from .stop_signals import StopSignals

#: seconds one ``spin_once`` waits for work: the longest a stop signal waits to be acted on
SPIN_TIMEOUT = 0.05


def spin_node(factory, name: str, args=None, errors: tuple = (ValueError,)) -> None:
    """Initialise rclpy, spin ``factory()`` until SIGINT, SIGTERM or a shutdown of the context; a
    configuration error is one line, exit 2."""
    node = None
    executor = None
    with StopSignals(repeat=False) as stops:
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            node = factory()
            executor = EventsExecutor()
            executor.add_node(node)
            while rclpy.ok():
                stops.spin_once(executor, SPIN_TIMEOUT)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RCLError:
            # the context was shut down from outside while the executor waited: not an error
            if rclpy.ok():
                raise
        except errors as exc:
            text = str(exc).removeprefix(f'{name}: ')      # the nodes' own messages name them already
            print(f'{name}: error: {text}', file=sys.stderr, flush=True)   # the runner keeps stdout quiet
            raise SystemExit(2)
        finally:
            if executor is not None:
                executor.shutdown()
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
