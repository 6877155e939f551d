"""The one-line errors of the command line, importable without ROS 2."""
from __future__ import annotations

import platform


class ToolError(RuntimeError):
    """A question the graph cannot answer (no such topic, type, node, parameter): one line, exit 2."""


class RunnerError(RuntimeError):
    """The graph did not produce its results (a node died, or the deadline passed)."""


def is_ros_import_error(exc: BaseException) -> bool:
    """True for the ModuleNotFoundError of a missing ROS 2 package (rclpy, a message package)."""
    name = (getattr(exc, 'name', None) or '').split('.')[0]
    return isinstance(exc, ModuleNotFoundError) and (
        name in ('rclpy', 'rosidl_runtime_py', 'builtin_interfaces', 'rcl_interfaces')
        or name.endswith('_msgs') or name.endswith('_srvs'))


def no_ros_message(what: str) -> str:
    return (f'{what} needs ROS 2 (rclpy), which is not installed here: PyPI publishes the ros-* wheels for '
            f'x86_64 only and this machine is {platform.machine()} (the headless trainer, --headless, runs '
            f'without it)')
