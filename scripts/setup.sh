#!/usr/bin/env bash
# Idempotent set-up for a fresh machine: Debian packages, a venv in .venv,
# and this project installed into it (editable) with the given extras.
#   scripts/setup.sh [extras]     e.g. scripts/setup.sh test,viz
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-viz}"

need_apt=()
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)
command -v make >/dev/null 2>&1 || need_apt+=(make)
command -v ip >/dev/null 2>&1 || need_apt+=(iproute2)
if [[ ",$extras," == *",viz,"* || ",$extras," == *",test,"* ]]; then
  # the native Rerun viewer renders headless with Mesa's software Vulkan driver
  dpkg -s mesa-vulkan-drivers >/dev/null 2>&1 || need_apt+=(mesa-vulkan-drivers)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing Debian packages: ${need_apt[*]}"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null \
      || echo "setup: warning: could not install ${need_apt[*]} (continuing)"
  else
    echo "setup: warning: missing Debian packages ${need_apt[*]} (run as root or install them)"
  fi
fi

# The firmware cross tests (tests/test_firmware_cross.py): the ARM embedded
# toolchain and QEMU's Cortex-M7 board. The first install downloads ~330 MB
# and takes ~2.5 GB on disk. A failed install stops the set-up.
if [[ ",$extras," == *",test,"* ]]; then
  need_cross=()
  for p in gcc-arm-none-eabi libnewlib-arm-none-eabi libstdc++-arm-none-eabi-newlib; do
    dpkg -s "$p" >/dev/null 2>&1 || need_cross+=("$p")
  done
  command -v qemu-system-arm >/dev/null 2>&1 || need_cross+=(qemu-system-arm)
  if [ ${#need_cross[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then
      echo "setup: installing the firmware cross toolchain and QEMU (first time: ~330 MB download, ~2.5 GB on disk): ${need_cross[*]}"
      if ! { apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive \
             apt-get install -y -qq --no-install-recommends "${need_cross[@]}" >/dev/null; }; then
        echo "setup: error: could not install ${need_cross[*]} (needed by tests/test_firmware_cross.py)" >&2
        exit 1
      fi
    else
      echo "setup: warning: missing Debian packages ${need_cross[*]}: tests/test_firmware_cross.py will fail (run as root or install them)" >&2
    fi
  fi
fi

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
stamp=".venv/.tracker-setup-$(cat pyproject.toml | sha1sum | cut -c1-12)-${extras//,/-}"
if [ ! -f "$stamp" ]; then
  echo "setup: installing the project and its dependencies (extras: $extras)"
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  # pip's own message says what failed; a failed install stops the set-up
  # (a missing extra must not show up later as silently skipped tests)
  if ! .venv/bin/python -m pip install -q -e ".[${extras}]"; then
    echo "setup: error: pip could not install the project with extras [${extras}] (see above)" >&2
    exit 1
  fi
  .venv/bin/python -c "import zenoh, msgpack, numpy, serial, scipy, cv2, pymavlink, pyModeS" \
    || { echo "setup: error: the project's dependencies do not import (see above)" >&2; exit 1; }
  touch "$stamp"
fi
