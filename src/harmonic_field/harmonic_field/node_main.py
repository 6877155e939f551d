"""The ``main()`` every node module shares: init, spin one node, one-line errors, clean shutdown."""
from __future__ import annotations

import rclpy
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
    except errors as exc:
        print(f'{name}: error: {exc}', flush=True)
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
