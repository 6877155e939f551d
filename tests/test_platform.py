"""Which platform case this run is in: ROS 2 present (x86_64) or the ROS-free core only."""
import importlib.util
import platform

import pytest

from conftest import HAVE_ROS, NO_ROS_REASON, imports_ros, _ROOT


def test_ros_wheels_present_where_published():
    """On x86_64 the pinned ros-* wheels are installed and rclpy imports; elsewhere the run says why not."""
    if platform.machine() != 'x86_64':
        pytest.skip(NO_ROS_REASON if not HAVE_ROS else 'ROS 2 installed by other means')
    assert HAVE_ROS, 'x86_64 without rclpy: make setup did not install the ros-* wheels'
    import rclpy  # noqa: F401
    for msgs in ('nav_msgs', 'geometry_msgs', 'lifecycle_msgs', 'diagnostic_msgs'):
        assert importlib.util.find_spec(msgs) is not None, msgs


def test_import_scan_finds_ros_modules():
    """The collection filter reads imports correctly: nodes reach rclpy, the cores do not."""
    src = _ROOT / 'src'
    assert imports_ros(src / 'robot_sim' / 'robot_sim' / 'sim_node.py')
    assert imports_ros(src / 'harmonic_nav' / 'harmonic_nav' / 'runner.py')
    assert not imports_ros(src / 'robot_sim' / 'robot_sim' / 'dynamics.py')
    assert not imports_ros(src / 'harmonic_field' / 'harmonic_field' / 'laplace.py')
