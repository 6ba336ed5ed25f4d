#!/usr/bin/env bash
# Run the whole suite in one pytest session (lint, Python 3.8 check, library
# tests, rostests) with ROS kept on loopback. Extra arguments go to pytest.
set -eo pipefail
cd "$(dirname "$0")/.."
# shellcheck disable=SC1091
source tools/env.sh
export ROS_HOME="$PWD/build/ros_home"
export ROS_LOG_DIR="$ROS_HOME/log"
mkdir -p "$ROS_LOG_DIR"
export MPLBACKEND=Agg
set +e
python -m pytest -ra --junitxml=build/test-results.xml "$@"
rc=$?
set -e
# pytest exits 5 when nothing ran: that is a failure, not a pass.
if [ "$rc" -eq 5 ]; then echo "0 passed, 0 failed: no test ran"; exit 1; fi
python tools/summary.py build/test-results.xml
exit "$rc"
