#!/usr/bin/env bash
# The test command of the README (`make test` calls it after `make setup`).
# Isolation: a private ROS log dir and rerun config; DDS on localhost; each test picks its own
# ROS domain id (conftest.py at the root). Slow experiments run only with --runslow.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
export ROS_LOG_DIR="$TMP/ros_log"
export XDG_CONFIG_HOME="$TMP/xdg"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
exec "$ROOT/scripts/with_env.sh" python -m pytest "$@"
