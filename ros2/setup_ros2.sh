#!/usr/bin/env bash
# Creates .venv-ros2: ROS 2 Jazzy (rclpy, Fast DDS, the standard message packages) from PyPI
# wheels in its own CPython 3.11 venv, builds ros2/ibvs_interfaces into it with plain cmake, and
# puts this checkout on its path (a .pth file) so that the bridge imports the project's schemas
# and services.common. `make ros2` runs it; idempotent: a stamp of the inputs' hash makes a second
# run a no-op (< 1 s).
#
# Why a separate venv: the ROS wheels install a .pth hook that re-executes Python with
# LD_LIBRARY_PATH set; that must not touch the project's own venv. x86_64 only (the wheels are
# manylinux_2_28 x86_64). ROS 2 users with a real install use `colcon build` instead (docs/ros2.md).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${IBVS_ROS2_VENV:-$ROOT/.venv-ros2}"
PKG="$ROOT/ros2/ibvs_interfaces"
REQ="$ROOT/ros2/requirements.txt"
PYTHON="${IBVS_ROS2_PYTHON:-python3.11}"

if [ "$(uname -m)" != "x86_64" ]; then
  echo "ros2/setup_ros2.sh: the ROS 2 Jazzy wheels exist for x86_64 only (this is $(uname -m)):" \
       "install ROS 2 Jazzy and colcon build ros2/ibvs_interfaces (docs/ros2.md)" >&2
  exit 3
fi

stamp_of() {  # the inputs that decide what is built: the pins, the interfaces, this script
  cat "$REQ" "$0" "$PKG"/package.xml "$PKG"/CMakeLists.txt "$PKG"/msg/*.msg "$PKG"/action/*.action \
    | sha256sum | cut -d' ' -f1
}
STAMP="$VENV/.ibvs-ros2-stamp"
want="$(stamp_of)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
  exit 0
fi

t0=$SECONDS
command -v "$PYTHON" >/dev/null || { echo "ros2/setup_ros2.sh: $PYTHON not found (the wheels pinned here are cp311)" >&2; exit 3; }
command -v cmake >/dev/null && command -v g++ >/dev/null || {
  echo "ros2/setup_ros2.sh: cmake and g++ are needed to build ros2/ibvs_interfaces (apt-get install cmake g++)" >&2; exit 3; }
test -x "$VENV/bin/python" || "$PYTHON" -m venv "$VENV"
"$VENV/bin/pip" install -q --disable-pip-version-check -r "$REQ" 2>&1 | { grep -v "^WARNING: Location" || true; }

# The project itself on the venv's path (not installed: its own deps are mostly not needed here).
echo "$ROOT" > "$VENV/lib/python3.11/site-packages/aerial_ibvs_checkout.pth"

# Fix 1: the wheels' exported cmake files hard-code the wheel builder's Python and numpy include
# directories (/opt/python/cp311-cp311/include/python3.11, .../site-packages/numpy/_core/include):
# point them at this venv's own.
py_inc="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
np_inc="$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')"
{ grep -rlE '/opt/python/cp3[0-9]+-cp3[0-9]+' "$VENV/share" --include='*.cmake' || true; } | while read -r f; do
  sed -i -E \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$np_inc#g" \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#$py_inc#g" "$f"
done

# Fix 2: the environment a ROS install's setup.bash would give (the wheels' bootstrap is told it
# is done, so that it does not re-execute cmake's Python children).
export AMENT_PREFIX_PATH="$VENV" _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
LD="$VENV/lib"
for d in "$VENV"/lib/python3.*/site-packages/ros_*.libs; do LD="$LD:$d"; done
export LD_LIBRARY_PATH="$LD${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

BUILD="$VENV/build/ibvs_interfaces"
rm -rf "$BUILD" && mkdir -p "$BUILD"
cmake -S "$PKG" -B "$BUILD" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >"$BUILD.log" 2>&1 \
  || { tail -30 "$BUILD.log" >&2; exit 1; }
cmake --build "$BUILD" -j "$(nproc)" >>"$BUILD.log" 2>&1 || { tail -30 "$BUILD.log" >&2; exit 1; }
cmake --install "$BUILD" >>"$BUILD.log" 2>&1 || { tail -30 "$BUILD.log" >&2; exit 1; }

"$VENV/bin/python" -c 'import rclpy, ibvs_interfaces.action, ibvs_interfaces.msg, schemas, zenoh' \
  || { echo "ros2/setup_ros2.sh: the built venv does not import rclpy + ibvs_interfaces + schemas" >&2; exit 1; }
echo "$want" > "$STAMP"
echo "ros2: $VENV ready (ROS 2 Jazzy, ibvs_interfaces built) in $((SECONDS - t0)) s"
