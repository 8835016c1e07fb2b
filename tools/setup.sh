#!/usr/bin/env bash
# Idempotent set-up of the ROS 2 Jazzy environment in .venv (see README, "Set-up").
#
# Four steps, each redone only when its inputs changed (hash stamps in .venv/.stamps, written
# only after the step succeeded, so an interrupted set-up redoes the interrupted step and
# nothing before it):
#   venv        .venv from Python 3.11
#   wheels      the pinned ROS and Python wheels of requirements.lock, then the repair of
#               their CMake exports (tools/fix_ros_cmake.py)
#   interfaces  gravsnake_interfaces, built with CMake into the venv prefix
#   package     gravsnake (editable) and the ROS layout: lib/gravsnake/<exe>, ament index,
#               share/gravsnake/{config,launch} (a link for each file: redone when a file is
#               added), setup.bash (its LD_LIBRARY_PATH lists the wheels' library directories,
#               so the step is redone when the wheels change)
# and then, every time, the byte-code of gravsnake's modules where it is missing or stale.
# A second run on an unchanged tree does no step, says so, and takes well under a second.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.stamps"
LOG="$VENV/interfaces-build.log"
PYTHON="${PYTHON:-python3.11}"
JOBS="${JOBS:-$(nproc 2>/dev/null || echo 2)}"

say() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] %s\n' "$*" >&2; exit 1; }
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }
# Names and contents of every file under a directory, in a stable order.
hash_tree() { (cd "$1" && find . -type f -print0 | LC_ALL=C sort -z | xargs -0 sha256sum) | sha256sum | cut -d' ' -f1; }
fresh() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp() { mkdir -p "$STAMPS"; printf '%s' "$2" > "$STAMPS/$1.tmp"; mv "$STAMPS/$1.tmp" "$STAMPS/$1"; }
skipped=()

command -v "$PYTHON" >/dev/null || PYTHON=python3
command -v "$PYTHON" >/dev/null || die "Python 3.11 is required and neither python3.11 nor python3 is on PATH"
"$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || \
  die "Python 3.11 is required (the ROS Jazzy wheels are cp311); found $("$PYTHON" --version 2>&1)"
for tool in cmake make cc c++; do
  command -v "$tool" >/dev/null || die "'$tool' is required and not on PATH"
done

# One set-up at a time: `make test` and `make demo` in two terminals share .venv and build/.
mkdir -p "$ROOT/build"
if command -v flock >/dev/null; then
  exec 9>"$ROOT/build/.setup.lock"
  flock -n 9 || { say "waiting for another set-up of this tree to finish"; flock 9; }
fi

# 0. The venv. Identified by the interpreter it was made from; a venv whose creation was
#    interrupted (no stamp, no working pip) is made again from scratch.
venv_id="$("$PYTHON" -c 'import sys; print(sys.version.split()[0], sys.base_prefix)')"
if fresh venv "$venv_id"; then
  skipped+=(venv)
elif [ -x "$VENV/bin/python" ] && [ -f "$VENV/pyvenv.cfg" ] \
     && [ "$("$VENV/bin/python" -c 'import sys; print(sys.version.split()[0], sys.base_prefix)' 2>/dev/null)" = "$venv_id" ] \
     && "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then
  stamp venv "$venv_id"     # a complete venv from before the stamps existed
  skipped+=(venv)
else
  say "creating $VENV from $("$PYTHON" -c 'import sys; print(sys.executable)')"
  rm -rf "$STAMPS"
  "$PYTHON" -m venv --clear "$VENV"
  stamp venv "$venv_id"
fi
PY="$VENV/bin/python"

# 1. Python and ROS wheels, exactly the pinned set: --no-deps, then pip check proves the
#    lock is complete (a dependency missing from it fails here, not at import time).
h_req="$(printf '%s %s' "$venv_id" "$(hash_of "$ROOT/requirements.lock")" | sha256sum | cut -d' ' -f1)"
if fresh requirements "$h_req"; then
  skipped+=(wheels)
else
  say "installing the pinned wheels (requirements.lock; about a minute from scratch)"
  rm -f "$STAMPS/requirements"
  "$PY" -m pip install --quiet --disable-pip-version-check --no-deps -r "$ROOT/requirements.lock"
  "$PY" -m pip check --disable-pip-version-check >/dev/null || {
    "$PY" -m pip check --disable-pip-version-check >&2 || true
    die "requirements.lock is incomplete (above); add the missing pins (make lock)"; }
  # The wheels' CMake exports point at their build machine's include dirs.
  "$PY" "$ROOT/tools/fix_ros_cmake.py"
  stamp requirements "$h_req"
fi

# 2. gravsnake_interfaces, built with CMake into the venv prefix: again when its files or the
#    ROS wheels (the ros-* pins) change.
h_ros="$(grep -i '^ros-' "$ROOT/requirements.lock" | sha256sum | cut -d' ' -f1)"
h_if="$(printf '%s %s %s' "$venv_id" "$h_ros" "$(hash_tree "$ROOT/gravsnake_interfaces")" | sha256sum | cut -d' ' -f1)"
BUILD="$ROOT/build/venv/gravsnake_interfaces"
if fresh interfaces "$h_if"; then
  skipped+=(interfaces)
else
  say "building gravsnake_interfaces (about 30 s; log: $LOG)"
  rm -f "$STAMPS/interfaces"
  # Remove what the previous build installed, so a deleted message leaves no stale module.
  if [ -f "$BUILD/install_manifest.txt" ]; then
    tr '\n' '\0' < "$BUILD/install_manifest.txt" | xargs -0 rm -f
  fi
  rm -rf "$BUILD" "$VENV"/lib/python3.11/site-packages/gravsnake_interfaces
  # The wheels' re-exec hook sets LD_LIBRARY_PATH; CMake's generators need the same.
  LD="$("$PY" -c 'import os; print(os.environ.get("LD_LIBRARY_PATH", ""))')"
  benv=(env LD_LIBRARY_PATH="$LD" PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV")
  { "${benv[@]}" cmake -S "$ROOT/gravsnake_interfaces" -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$LOG" 2>&1 \
    && "${benv[@]}" cmake --build "$BUILD" -j "$JOBS" >> "$LOG" 2>&1 \
    && cmake --install "$BUILD" >> "$LOG" 2>&1; } \
    || { tail -n 30 "$LOG" >&2; die "building gravsnake_interfaces failed; log: $LOG"; }
  # Every interface kind the package defines must import.
  kinds=""
  for kind in msg srv action; do
    [ -d "$ROOT/gravsnake_interfaces/$kind" ] && kinds="$kinds gravsnake_interfaces.$kind"
  done
  "$PY" -c "import importlib, sys; [importlib.import_module(m) for m in sys.argv[1:]]" $kinds \
    || die "gravsnake_interfaces built but does not import; log: $LOG"
  stamp interfaces "$h_if"
fi

# 3. gravsnake itself (editable) and the ROS layout ros2 run expects.
h_pkg="$(printf '%s %s %s' "$venv_id" "$h_req" "$(hash_of "$ROOT/setup.py" "$ROOT/setup.cfg" "$ROOT/package.xml" \
          "$ROOT/resource/gravsnake" "$ROOT/tools/install_ros_layout.py")" \
          "$(cd "$ROOT" && find config launch -type f -not -path '*/__pycache__/*' | LC_ALL=C sort)" | sha256sum | cut -d' ' -f1)"
if fresh package "$h_pkg" && [ -x "$VENV/lib/gravsnake/controller" ] && [ -f "$VENV/setup.bash" ]; then
  skipped+=(package)
else
  say "installing gravsnake (editable) and lib/gravsnake executables"
  rm -f "$STAMPS/package"
  # (PYTHONWARNINGS: setuptools warns about every editable install, whatever the layout)
  PYTHONWARNINGS=ignore "$PY" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$ROOT"
  "$PY" "$ROOT/tools/install_ros_layout.py"
  stamp package "$h_pkg"
fi

# 4. Byte-code of the package's modules, where missing or stale (a second or less): every node
#    process imports them, and a shell with PYTHONDONTWRITEBYTECODE set would otherwise compile
#    them again at each start (some 0.15 s of CPU a node, hundreds of starts in `make test`).
"$PY" -m compileall -q -j 0 "$ROOT/gravsnake_control" "$ROOT/gravsnake_sim" >/dev/null \
  || die "compiling gravsnake's modules failed (a syntax error?): $PY -m compileall gravsnake_control gravsnake_sim"

if [ ${#skipped[@]} -gt 0 ]; then
  say "up to date, skipped: ${skipped[*]}"
fi
say "ready: $VENV; for ROS commands in a shell: source ${VENV#"$PWD"/}/setup.bash"
