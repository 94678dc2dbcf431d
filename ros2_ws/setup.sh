#!/usr/bin/env bash
# Set up the workspace on a plain Debian 12 machine, or on top of a sourced ROS 2 Jazzy.
#
#   bash ros2_ws/setup.sh        (what `make test`, `make demo` and `make bench` call first)
#
# Steps, each skipped when already done (stamps in ros2_ws/.stamps):
#   1. system tools: python3.11 with headers, cmake, gcc, g++, make; Stockfish and xmllint
#      from Debian's packages when absent (apt-get, as root);
#   2. a venv in ros2_ws/venv with the exact pins of requirements.txt (ROS 2 Jazzy wheels,
#      build tooling, numpy, ruckig, ...), or of requirements-extra.txt on top of a
#      sourced ROS 2 Jazzy (ROS_DISTRO=jazzy);
#   3. the wheel fix: the wheels' exported CMake files name the build container's Python
#      and numpy include folders; point them at this interpreter and this venv's numpy;
#   4. colcon build of src/ into ros2_ws/install, again only when a source file changed;
#   5. the installed nodes' numba kernels compiled into the cache, after each build.
set -euo pipefail

WS=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
ROOT=$(dirname "$WS")
VENV="$WS/venv"
STAMPS="$WS/.stamps"
PYTHON=${PYTHON:-python3}
mkdir -p "$STAMPS" "$WS/log"

log() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }
hash_of() { sha256sum "$@" | sha256sum | cut -c1-16; }

t0=$(date +%s)

# --- 1. system tools -----------------------------------------------------------------
for tool in cmake gcc g++ make; do
  command -v "$tool" >/dev/null 2>&1 \
    || die "missing system tool '$tool': install it (Debian: apt-get install cmake gcc g++ make)"
done
command -v "$PYTHON" >/dev/null 2>&1 || die "missing system tool '$PYTHON' (Python 3.11)"
pyver=$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
[ "$pyver" = "3.11" ] || die "'$PYTHON' is Python $pyver; the ROS 2 Jazzy wheels need 3.11 (set PYTHON=...)"
pyinc=$("$PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
[ -f "$pyinc/Python.h" ] || die "missing Python headers: $pyinc/Python.h (Debian: apt-get install python3.11-dev)"

apt_pkgs=()
command -v stockfish >/dev/null 2>&1 || [ -x /usr/games/stockfish ] || apt_pkgs+=(stockfish)
command -v xmllint >/dev/null 2>&1 || apt_pkgs+=(libxml2-utils)
if [ ${#apt_pkgs[@]} -gt 0 ]; then
  [ "$(id -u)" = 0 ] || die "missing Debian packages: ${apt_pkgs[*]} (run: sudo apt-get install ${apt_pkgs[*]})"
  log "installing Debian packages: ${apt_pkgs[*]}"
  if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${apt_pkgs[@]}"; } \
      >"$WS/log/apt.log" 2>&1; then
    tail -n 5 "$WS/log/apt.log" >&2
    die "apt-get could not install: ${apt_pkgs[*]} (full log: ros2_ws/log/apt.log)"
  fi
fi

# --- 2. the venv -----------------------------------------------------------------------
if [ "${ROS_DISTRO:-}" = "jazzy" ]; then
  reqs="$WS/requirements-extra.txt"; venv_args=(--system-site-packages); flavour=ros-install
else
  reqs="$WS/requirements.txt"; venv_args=(); flavour=wheels
fi
want="$flavour-$pyver-$(hash_of "$reqs")"
if [ "$(cat "$STAMPS/venv" 2>/dev/null)" != "$want" ]; then
  log "creating the venv ($flavour, pins: ${reqs#"$ROOT"/})"
  rm -rf "$VENV"
  "$PYTHON" -m venv "${venv_args[@]}" "$VENV" || die "python3 -m venv failed (Debian: apt-get install python3.11-venv)"
  "$VENV/bin/python" -m pip install -q --upgrade pip >"$WS/log/pip.log" 2>&1 || true
  if ! "$VENV/bin/python" -m pip install --no-input --progress-bar off -r "$reqs" >>"$WS/log/pip.log" 2>&1; then
    grep -E '^(ERROR|error:)' "$WS/log/pip.log" | head -n 8 >&2 || tail -n 8 "$WS/log/pip.log" >&2
    die "pip could not install the pinned wheels of ${reqs#"$ROOT"/} (full log: ros2_ws/log/pip.log)"
  fi
  echo "$want" >"$STAMPS/venv"
  rm -f "$STAMPS/wheelfix" "$STAMPS/build"
else
  log "venv up to date"
fi

# --- 3. the wheel fix ------------------------------------------------------------------
if [ "$flavour" = wheels ] && [ "$(cat "$STAMPS/wheelfix" 2>/dev/null)" != "$pyinc" ]; then
  npinc=$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')
  mapfile -t files < <(grep -rl '/opt/python/cp311-cp311' "$VENV/share" --include='*.cmake' || true)
  log "rewriting the build container's paths in ${#files[@]} CMake files"
  for f in "${files[@]}"; do
    sed -i -e "s#/opt/python/cp311-cp311/include/python3.11#$pyinc#g" \
           -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$npinc#g" "$f"
  done
  echo "$pyinc" >"$STAMPS/wheelfix"
fi

# --- 4. colcon build -------------------------------------------------------------------
src_hash=$(cd "$ROOT" && find src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' \
  -not -path '*/.pytest_cache/*' -not -path '*/.mypy_cache/*' | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -c1-16)
if [ "$(cat "$STAMPS/build" 2>/dev/null)" != "$src_hash" ] || [ ! -f "$WS/install/setup.bash" ]; then
  log "colcon build (log: ros2_ws/log/build.log)"
  (
    set +u
    # shellcheck disable=SC1091
    source "$VENV/bin/activate"
    export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
    cd "$WS"
    colcon --log-base "$WS/log/colcon" build --base-paths "$ROOT/src" \
      --build-base "$WS/build" --install-base "$WS/install" \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      >"$WS/log/build.log" 2>&1
  ) || { tail -n 30 "$WS/log/build.log" >&2; die "colcon build failed (full log: ros2_ws/log/build.log)"; }
  echo "$src_hash" >"$STAMPS/build"
else
  log "build up to date"
fi

# --- 5. numba kernels of the installed nodes -------------------------------------------
# Compiled once per build into NUMBA_CACHE_DIR (about 30 s cold: the control step, the
# plant and the controller's compiled loop), so that the first node start does not pay it
# inside a test's or the demo's wait. A failure is not fatal: the nodes compile on start.
if [ "$(cat "$STAMPS/numba" 2>/dev/null)" != "$src_hash" ]; then
  log "compiling the numba kernels of the installed nodes (cached in ros2_ws/.numba_cache)"
  if (
    set +u
    # shellcheck disable=SC1091
    source "$WS/env.sh"
    cd "$WS"
    python -c 'from delta_control import fast, native_loop; fast.warm_up()' \
      >"$WS/log/numba.log" 2>&1
  ); then
    echo "$src_hash" >"$STAMPS/numba"
  else
    log "warning: numba warm-up failed (ros2_ws/log/numba.log); nodes compile on start"
  fi
fi
log "done in $(( $(date +%s) - t0 )) s"
