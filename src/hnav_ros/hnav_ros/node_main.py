"""The ``main()`` every node module shares: init, spin one node, one-line errors, clean shutdown."""
from __future__ import annotations

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException


def spin_node(factory, name: str, args=None, errors: tuple = (ValueError,)) -> None:
    """Initialise rclpy, spin ``factory()`` until shutdown; a configuration error is one line, exit 2."""
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # SIGINT while the executor builds its wait set: the signal handler has shut the context down
        # between two checks (seen on a normal end of a soak run). That is a shutdown, not an error.
        if rclpy.ok():
            raise
    except errors as exc:
        print(f'{name}: error: {exc}', flush=True)
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
