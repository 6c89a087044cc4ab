#!/usr/bin/env bash
# Installs what the real-client checks need: the rerun Python SDK (which ships the viewer
# binary) in a project-local venv, and software Vulkan so the viewer can render headless;
# numpy for the export check; Foxglove's mcap + mcap-ros2-support and rosbags, the two
# independent ROS 2 decoders the MCAP check reads `run --record` with; eclipse-zenoh, the peer
# that stands in for a ROS 2 camera and subscriber in the live ROS 2 check.
# Idempotent; safe to run on every CI run.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
venv="$here/.venv"
pkgs=(xvfb mesa-vulkan-drivers libvulkan1 libgl1-mesa-dri libegl1 libxkbcommon-x11-0 xauth)
missing=()
for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
if [[ ! -x "$venv/bin/python" ]]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import rerun, sys; sys.exit(0 if rerun.__version__ == "0.36.3" else 1)' 2>/dev/null; then
  echo "setup: installing rerun-sdk 0.36.3 into $venv"
  "$venv/bin/pip" install -q "rerun-sdk[datafusion]==0.36.3" numpy pillow
fi
if ! "$venv/bin/python" -c 'import mcap, mcap_ros2, rosbags' 2>/dev/null; then
  echo "setup: installing mcap, mcap-ros2-support and rosbags into $venv"
  "$venv/bin/pip" install -q "mcap==1.6.0" "mcap-ros2-support==0.6.0" "rosbags==0.11.9"
fi
if ! "$venv/bin/python" -c 'import importlib.metadata as m, sys; sys.exit(0 if m.version("eclipse-zenoh") == "1.10.2" else 1)' 2>/dev/null; then
  echo "setup: installing eclipse-zenoh 1.10.2 into $venv (the live ROS 2 check's peer)"
  "$venv/bin/pip" install -q "eclipse-zenoh==1.10.2"
fi
"$venv/bin/rerun" analytics disable >/dev/null 2>&1 || true
echo "setup: viewer check ready ($("$venv/bin/python" -c 'import rerun; print("rerun-sdk", rerun.__version__)'))"
