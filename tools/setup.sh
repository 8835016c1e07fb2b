#!/usr/bin/env bash
# Idempotent set-up of the ROS 2 Jazzy environment in .venv (see README, "Set-up").
# Each step runs only when its inputs changed (hash stamps in .venv/.stamps), so a
# second run on an unchanged tree takes about a second.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.stamps"
PYTHON="${PYTHON:-python3.11}"
JOBS="${JOBS:-2}"

say() { printf '[setup] %s\n' "$*"; }
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }
fresh() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp() { mkdir -p "$STAMPS"; printf '%s' "$2" > "$STAMPS/$1"; }

command -v "$PYTHON" >/dev/null || PYTHON=python3
"$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || {
  echo "[setup] Python 3.11 is required (the ROS Jazzy wheels are cp311); found $("$PYTHON" --version)" >&2; exit 1; }
for tool in cmake make cc c++; do
  command -v "$tool" >/dev/null || { echo "[setup] '$tool' is required and not on PATH" >&2; exit 1; }
done

if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"
mkdir -p "$STAMPS"

# 1. Python and ROS wheels, pinned.
h=$(hash_of "$ROOT/requirements.lock")
if ! fresh requirements "$h"; then
  say "installing the pinned wheels (requirements.lock)"
  "$PY" -m pip install --quiet --disable-pip-version-check -r "$ROOT/requirements.lock"
  # The wheels' CMake exports point at their build machine's include dirs.
  "$PY" "$ROOT/tools/fix_ros_cmake.py"
  rm -f "$STAMPS/interfaces"   # new wheels: rebuild the interfaces against them
  stamp requirements "$h"
fi

# 2. gravsnake_interfaces, built with CMake into the venv prefix.
h=$(hash_of "$ROOT"/gravsnake_interfaces/CMakeLists.txt "$ROOT"/gravsnake_interfaces/package.xml \
      "$ROOT"/gravsnake_interfaces/*/*.msg "$ROOT"/gravsnake_interfaces/*/*.action)
if ! fresh interfaces "$h"; then
  say "building gravsnake_interfaces (about 20 s)"
  BUILD="$ROOT/build/venv/gravsnake_interfaces"
  rm -rf "$BUILD"
  # The wheels' re-exec hook sets LD_LIBRARY_PATH; CMake's generators need the same.
  LD="$("$PY" -c 'import os; print(os.environ.get("LD_LIBRARY_PATH", ""))')"
  env LD_LIBRARY_PATH="$LD" PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" \
    cmake -S "$ROOT/gravsnake_interfaces" -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$STAMPS/../interfaces-build.log" 2>&1 \
    && env LD_LIBRARY_PATH="$LD" PATH="$VENV/bin:$PATH" cmake --build "$BUILD" -j "$JOBS" >> "$STAMPS/../interfaces-build.log" 2>&1 \
    && cmake --install "$BUILD" >> "$STAMPS/../interfaces-build.log" 2>&1 \
    || { echo "[setup] building gravsnake_interfaces failed; log: $VENV/interfaces-build.log" >&2; tail -n 30 "$VENV/interfaces-build.log" >&2; exit 1; }
  "$PY" -c 'import gravsnake_interfaces.action, gravsnake_interfaces.msg, gravsnake_interfaces.srv'
  stamp interfaces "$h"
fi

# 3. gravsnake itself (editable) and the ROS layout ros2 run expects.
h=$(hash_of "$ROOT/setup.py" "$ROOT/setup.cfg" "$ROOT/package.xml" "$ROOT/tools/install_ros_layout.py")
if ! fresh package "$h"; then
  say "installing gravsnake (editable) and lib/gravsnake executables"
  "$PY" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$ROOT"
  "$PY" "$ROOT/tools/install_ros_layout.py"
  stamp package "$h"
fi
say "ready: $VENV"
