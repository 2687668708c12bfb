#!/usr/bin/env bash
# Set up everything the tests need, build the firmware host library, and run
# the whole test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh test,viz
export PYTHONDONTWRITEBYTECODE=1
# setup.sh installed the ARM toolchain and QEMU: their absence is a failure here, not a skip.
export TFW_REQUIRE_CROSS=1
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ $rc -eq 5 ]; then
  echo "run-tests: pytest collected no tests: the suite is broken" >&2
  exit 1
fi
exit $rc
