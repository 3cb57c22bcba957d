#!/usr/bin/env bash
# One-shot, idempotent set-up: Debian packages, the pinned virtual environment,
# and the colcon build of ros2_ws.  A second run takes seconds.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
PYTHON=${PYTHON:-python3}
VENV=$root/.venv

log() { printf '[setup] %s\n' "$*"; }

# 1. Debian packages (only the missing ones; apt is skipped when all are there).
missing=()
while read -r pkg; do
  case "$pkg" in ''|\#*) continue ;; esac
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done < apt-packages.txt
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null; then SUDO=sudo; else SUDO=; fi
  log "installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# 2. Virtual environment with the pinned requirements.
stamp=$VENV/.requirements.sha256
want=$(sha256sum requirements.txt | cut -d' ' -f1)
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  log "installing pinned requirements (first run takes a few minutes)"
  "$VENV/bin/python" -m pip install -q --upgrade "pip<26"
  "$VENV/bin/python" -m pip install -q -r requirements.txt
  echo "$want" > "$stamp"
else
  log "virtual environment up to date"
fi

# 3. colcon build (symlink install: the workspace runs the sources in src/).
# shellcheck disable=SC1091
source "$VENV/bin/activate"
cd "$root/ros2_ws"
src_hash=$(cd "$root/src" && find . \( -name setup.py -o -name setup.cfg -o -name package.xml \
  -o -name CMakeLists.txt -o -name '*.msg' \
  -o -path './*/config/*' -o -path './*/launch/*' -o -path './*/bin/*' -o -path './*/resource/*' \
  -o -path './*/default_checkpoint/*' \) -type f -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
build_stamp=$root/ros2_ws/install/.uesf-build.sha256
if [ ! -f "$build_stamp" ] || [ "$(cat "$build_stamp")" != "$src_hash" ]; then
  # src/tf2_msgs builds tf2_msgs' messages (not on PyPI) with the rosidl generators and
  # ament_cmake from the venv; where an underlay already provides tf2_msgs it is skipped.
  skip=()
  if python -c "import tf2_msgs.msg" 2>/dev/null && \
      ! python -c "import tf2_msgs, sys; sys.exit('ros2_ws/install' not in tf2_msgs.__path__[0])" 2>/dev/null; then
    skip=(--packages-skip tf2_msgs)
  fi
  log "colcon build"
  CMAKE_PREFIX_PATH=$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH} \
  AMENT_PREFIX_PATH=$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH} \
  colcon --log-base log build --base-paths ../src --symlink-install "${skip[@]}" \
    --event-handlers console_cohesion- summary+ >/dev/null
  echo "$src_hash" > "$build_stamp"
else
  log "colcon workspace up to date"
fi
log "ready: source ros2_ws/install/setup.bash"
