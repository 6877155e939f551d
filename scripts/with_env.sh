#!/usr/bin/env bash
# Run a command inside the project's environment: the venv, the ROS 2 wheels and ros2_ws/install.
# Usage: scripts/with_env.sh CMD [ARGS...]   (`python` means the venv's own interpreter)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ ! -f "$ROOT/ros2_ws/install/setup.bash" ]]; then
  echo "harmonic_nav: not set up yet; run 'make setup' first" >&2
  exit 2
fi
# colcon's setup scripts reference unset variables: relax -u while sourcing.
set +u
# shellcheck disable=SC1091
source "$ROOT/ros2_ws/install/setup.bash"
set -u
export PATH="$ROOT/.venv/bin:$PATH"
export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:-}:$ROOT/.venv"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$ROOT/ros2_ws/log/ros}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export HNAV_ROOT="$ROOT"
cmd="$1"; shift
if [[ "$cmd" == python ]]; then cmd="$ROOT/.venv/bin/python"; fi
exec "$cmd" "$@"
