"""Which platform case this run is in: ROS 2 present (x86_64) or the ROS-free core only."""
import importlib.util
import platform

import pytest

from conftest import HAVE_ROS, NO_ROS_REASON, _ROOT, hnav, imports_ros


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


@pytest.mark.parametrize('args', [['run', '--env', 'two_room', '--trials', '2'], ['eval', '--env', 'two_room'],
                                  ['up', '--env', 'two_room'], ['topic', 'list'], ['node', 'list']],
                         ids=lambda a: a[0])
def test_graph_commands_without_ros_say_why_in_one_line_and_write_nothing(args, tmp_path):
    if HAVE_ROS:
        pytest.skip('ROS 2 is installed: the graph commands run (tested elsewhere)')
    extra = ['--out', str(tmp_path / 'run')] if args[0] == 'run' else []
    out = hnav(*args, *extra, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().count('\n') == 0 and 'needs ROS 2' in out.stderr and platform.machine() in out.stderr
    assert not (tmp_path / 'run').exists()
