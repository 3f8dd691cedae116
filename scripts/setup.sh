#!/usr/bin/env bash
# Installs StackLens into ./.venv: system libraries, the pinned torch build, the package.
#   bash scripts/setup.sh          # to run the app
#   bash scripts/setup.sh --dev    # also test tools and Debian's chromium for the browser test
# Safe to run again: every step is skipped or quick when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

dev=0
[ "${1:-}" = "--dev" ] && dev=1

need_apt=()
# open3d loads libusb at import time.
[ -e /usr/lib/x86_64-linux-gnu/libusb-1.0.so.0 ] || [ -e /usr/lib/aarch64-linux-gnu/libusb-1.0.so.0 ] \
  || need_apt+=(libusb-1.0-0)
[ "$dev" = 1 ] && ! command -v chromium >/dev/null && need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  echo "setup: installing system packages: ${need_apt[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv
pip=(.venv/bin/python -m pip --disable-pip-version-check -q)
# torch first, pinned to the build on this machine's disk, so nothing later pulls a newer one.
if ! .venv/bin/python -c "import torch, torchvision" 2>/dev/null; then
  # The CUDA build takes about 5.6 GB in .venv; fail early, with the reason, not halfway through.
  free_kb=$(df -Pk .venv | awk 'NR == 2 {print $4}')
  if [ "$free_kb" -lt $((7 * 1024 * 1024)) ]; then
    echo "setup: torch needs about 7 GB free for .venv, but only $((free_kb / 1024)) MB are free here:" >&2
    df -h .venv >&2
    echo "setup: free some disk space and run this script again" >&2
    exit 1
  fi
  echo "setup: installing torch 2.14.1 / torchvision 0.29.1 (a few minutes)"
  if ! "${pip[@]}" install torch==2.14.1 torchvision==0.29.1 > .venv/setup-torch.log 2>&1; then
    grep -v "is ignored: it is neither" .venv/setup-torch.log >&2
    echo "setup: installing torch failed (full log: .venv/setup-torch.log)" >&2
    exit 1
  fi
fi
extra=""
[ "$dev" = 1 ] && extra="[dev]"
echo "setup: installing stacklens${extra}"
if ! "${pip[@]}" install -e ".${extra}" > .venv/setup.log 2>&1; then
  grep -v "is ignored: it is neither" .venv/setup.log >&2
  echo "setup: pip failed (full log: .venv/setup.log)" >&2
  exit 1
fi
.venv/bin/python -c "import annotator, models, sim, app, viser, open3d, pybullet, torch" \
  || { echo "setup: the installation is incomplete (see the messages above)" >&2; exit 1; }
echo "setup: done — .venv/bin/stacklens is ready"
