#!/usr/bin/env bash
# Set up and run the main job: the whole system in simulation on this machine
# (router, every service, the three hardware simulators on ptys), with a live
# summary; opens the Rerun viewer when there is a display, else saves a recording.
# Extra arguments go to `tracker sim` (e.g. --scenario figure8 --duration 60 --headless).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh viz
exec .venv/bin/tracker sim "$@"
