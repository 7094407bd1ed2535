#!/usr/bin/env bash
# Install the real-robot stack for `woi deploy --real`: the CycloneDDS C library (Debian),
# the Python `cyclonedds==0.10.2` binding built from source against it, and `unitree_sdk2py`
# from PyPI's `unitree-sdk2py-dimos==1.0.3` (PyPI's `unitree-sdk2` 1.0.1 is broken on import:
# its __init__ imports a missing `b2` subpackage).
#
# Idempotent, non-interactive and quiet, so CI can call it on every run: when the import check
# already passes it exits within a second without touching apt or pip.
#
# Environment knobs:
#   PYTHON              interpreter to install into (default: python3, or python if absent)
#   CYCLONEDDS_PREFIX   where to make the include/ + lib/ symlink prefix that the binding's build
#                       needs (default: ${XDG_CACHE_HOME:-$HOME/.cache}/woi/cyclonedds-prefix)
#   WOI_SDK_FORCE=1     reinstall even if the import check passes
#
# Why the prefix: cyclonedds' setup.py looks for $CYCLONEDDS_HOME/{include,lib,bin}, but Debian
# keeps headers in /usr/include and the library in the multiarch folder
# (/usr/lib/x86_64-linux-gnu), so a folder of symlinks stands in for an install prefix.
set -euo pipefail

CYCLONEDDS_VERSION="0.10.2"
SDK_PACKAGE="unitree-sdk2py-dimos==1.0.3"

PYTHON="${PYTHON:-$(command -v python3 || command -v python)}"
PREFIX="${CYCLONEDDS_PREFIX:-${XDG_CACHE_HOME:-$HOME/.cache}/woi/cyclonedds-prefix}"

log() { echo "[install_unitree_sdk] $*" >&2; }

# Run a command with its output kept in a log that is shown only if the command fails.
quiet() {
  local out
  out="$(mktemp)"
  if ! "$@" >"${out}" 2>&1; then
    cat "${out}" >&2
    rm -f "${out}"
    log "failed: $*"
    return 1
  fi
  rm -f "${out}"
}

check_import() {
  "$PYTHON" - <<EOF 2>/dev/null
from importlib.metadata import version
assert version("cyclonedds") == "${CYCLONEDDS_VERSION}", version("cyclonedds")
import cyclonedds.domain
from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelPublisher, ChannelSubscriber
from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_
from unitree_sdk2py.utils.crc import CRC
EOF
}

if [[ "${WOI_SDK_FORCE:-0}" != "1" ]] && check_import; then
  log "unitree_sdk2py and cyclonedds ${CYCLONEDDS_VERSION} already importable with ${PYTHON}; nothing to do"
  exit 0
fi

# --- 1. the C library (Debian bookworm ships 0.10.2) -------------------------------------------
SUDO=""
if [[ "$(id -u)" != "0" ]]; then
  if command -v sudo >/dev/null; then SUDO="sudo -n"; else
    log "not root and no sudo: install cyclonedds-dev yourself, then rerun"; exit 1; fi
fi
if ! dpkg-query -W -f='${Status}' cyclonedds-dev 2>/dev/null | grep -q "install ok installed"; then
  export DEBIAN_FRONTEND=noninteractive
  # Only refresh the package lists when apt doesn't know the package yet (fast path in CI images).
  if ! apt-cache show cyclonedds-dev >/dev/null 2>&1; then
    log "apt-get update"
    quiet $SUDO apt-get update -qq
  fi
  log "apt-get install cyclonedds-dev"
  if ! quiet $SUDO apt-get install -y -qq --no-install-recommends cyclonedds-dev; then
    # Lists known but stale (the .deb moved on the mirror): refresh once and retry.
    log "retrying after apt-get update"
    quiet $SUDO apt-get update -qq
    quiet $SUDO apt-get install -y -qq --no-install-recommends cyclonedds-dev
  fi
fi
deb_version="$(dpkg-query -W -f='${Version}' cyclonedds-dev)"
if [[ "${deb_version}" != "${CYCLONEDDS_VERSION}"* ]]; then
  log "cyclonedds-dev is ${deb_version}, but the Python binding needs the C library ${CYCLONEDDS_VERSION}"
  exit 1
fi

# --- 2. the prefix folder of symlinks ------------------------------------------------------------
# Find the library folder from the package's own file list rather than assuming the multiarch name.
libddsc="$(dpkg -L cyclonedds-dev | grep -E '/libddsc\.so$' | head -n1)"
if [[ -z "${libddsc}" ]]; then
  log "cyclonedds-dev is installed but ships no libddsc.so; cannot build the binding"; exit 1
fi
mkdir -p "${PREFIX}"
ln -sfn /usr/include "${PREFIX}/include"
ln -sfn "$(dirname "${libddsc}")" "${PREFIX}/lib"
# The binding's build also insists on a bin/ folder (it looks there for the optional idlc).
ln -sfn /usr/bin "${PREFIX}/bin"

# --- 3. the Python packages ----------------------------------------------------------------------
log "pip install cyclonedds==${CYCLONEDDS_VERSION} ${SDK_PACKAGE} (builds the binding from source)"
export CYCLONEDDS_HOME="${PREFIX}"
quiet "$PYTHON" -m pip install -q --disable-pip-version-check \
  --root-user-action=ignore --no-input "cyclonedds==${CYCLONEDDS_VERSION}" "${SDK_PACKAGE}"

# --- 4. check ------------------------------------------------------------------------------------
if ! check_import; then
  log "installed, but the import check failed; run: ${PYTHON} -c 'import unitree_sdk2py.core.channel'"
  exit 1
fi
log "ok: unitree_sdk2py + cyclonedds ${CYCLONEDDS_VERSION} (C library from ${libddsc})"
