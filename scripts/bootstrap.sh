#!/usr/bin/env bash
# Make (or bring up to date) the project's Python environment in <repo>/.venv:
#   1. python3.11 -m venv .venv                      (the ROS 2 Jazzy wheels are cp311 only)
#   2. pip install -r requirements.txt               (everything pinned)
#   3. patch the wheels' exported CMake files        (/opt/python/cp311-cp311 paths of their build machine)
#   4. cmake build + install of msg_defs/ (hexapod_msgs) into the venv prefix
#   5. pip install -e . (hexapod_ros; the hexapod-* console scripts land in .venv/bin, the nodes do not)
# Idempotent: each step keeps a stamp (sha256 of what it depends on) in .venv/.bootstrap/ and is skipped when
# unchanged, so a run on a set-up tree takes a few milliseconds. Progress goes to stderr, logs to .venv/.bootstrap/.
# Env: PYTHON=/path/to/python3.11 to choose the interpreter; BOOTSTRAP_FORCE=1 to redo every step;
#      HEXAPOD_WHEELHOUSE=DIR for the local copy of the pinned wheels (default ~/.cache/hexapod_ros/wheels),
#      HEXAPOD_WHEELHOUSE=none to install straight from the index.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STATE="$VENV/.bootstrap"

say() { printf 'bootstrap: %s\n' "$*" >&2; }
die() { printf 'bootstrap: ERROR: %s\n' "$*" >&2; exit 1; }

# --- keys ------------------------------------------------------------------------------------------------
# sha256 of a list of files (names relative to ROOT and contents); missing files hash as absent.
hash_files() {
    (
        cd "$ROOT"
        for f in "$@"; do
            if [[ -f "$f" ]]; then
                printf '%s\0' "$f"
                sha256sum <"$f"
            else
                printf '%s\0absent\n' "$f"
            fi
        done
    ) | sha256sum | cut -c1-64
}
msg_files() { (cd "$ROOT" && find msg_defs -type f ! -name '*.pyc' ! -path '*/__pycache__/*' | LC_ALL=C sort); }

SELF="scripts/bootstrap.sh"
WHEELHOUSE="${HEXAPOD_WHEELHOUSE:-${XDG_CACHE_HOME:-$HOME/.cache}/hexapod_ros/wheels}"
# Interpreter identity is part of the key: a different Python means a different venv.
PYTHON_WANT="${PYTHON:-}"
if [[ -z "$PYTHON_WANT" ]]; then
    if command -v python3.11 >/dev/null 2>&1; then PYTHON_WANT=python3.11; else PYTHON_WANT=python3; fi
fi
KEY_REQ="$(hash_files requirements.txt "$SELF")"
# shellcheck disable=SC2046
KEY_MSG="$KEY_REQ-$(hash_files $(msg_files))"
KEY_PKG="$KEY_REQ-$(hash_files setup.py setup.cfg package.xml resource/hexapod_ros)"

stamp_ok() { [[ -z "${BOOTSTRAP_FORCE:-}" && -f "$STATE/$1" && "$(cat "$STATE/$1")" == "$2" ]]; }
stamp_set() { printf '%s\n' "$2" >"$STATE/$1"; }

# Fast path: everything done for exactly these inputs (no lock, no Python start).
if [[ -x "$VENV/bin/python" ]] && stamp_ok req "$KEY_REQ" && stamp_ok msg "$KEY_MSG" && stamp_ok pkg "$KEY_PKG"; then
    exit 0
fi

# --- slow path: one bootstrap at a time --------------------------------------------------------------------
# (the lock lives outside .venv, which step 1 may delete)
if command -v flock >/dev/null 2>&1; then
    exec 9>"${TMPDIR:-/tmp}/hexapod-bootstrap-$(printf '%s' "$ROOT" | sha256sum | cut -c1-16).lock"
    flock 9
fi
T0=$SECONDS

# 1. venv
if [[ ! -x "$VENV/bin/python" ]] || ! "$VENV/bin/python" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; then
    command -v "$PYTHON_WANT" >/dev/null 2>&1 || die "no $PYTHON_WANT found (need Python 3.11: the ROS 2 Jazzy wheels are cp311)"
    "$PYTHON_WANT" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null \
        || die "$PYTHON_WANT is $("$PYTHON_WANT" -V 2>&1), need Python 3.11 (set PYTHON=/path/to/python3.11)"
    say "creating .venv with $("$PYTHON_WANT" -c 'import sys; print(sys.executable, sys.version.split()[0])')"
    rm -rf "$VENV"
    "$PYTHON_WANT" -m venv "$VENV"
fi
mkdir -p "$STATE"
PY="$VENV/bin/python"
export PATH="$VENV/bin:$PATH"
# A sourced ROS installation must not leak into the build.
unset AMENT_PREFIX_PATH COLCON_PREFIX_PATH PYTHONPATH ROS_DISTRO ROS_VERSION || true

run_logged() {  # run_logged LOGNAME cmd... : output to a log, its tail on failure
    local log="$STATE/$1.log"; shift
    if ! "$@" >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        die "failed: $* (whole log: $log)"
    fi
}

# 2. requirements
if ! stamp_ok req "$KEY_REQ"; then
    rm -f "$STATE/req" "$STATE/msg" "$STATE/pkg"
    t=$SECONDS
    PIP=("$PY" -m pip --disable-pip-version-check)
    # the pinned pip first, so that one pip version resolves the whole set
    PIP_PIN="$(grep -E '^pip==' "$ROOT/requirements.txt" | head -n 1 || true)"
    if [[ -n "$PIP_PIN" && "$("$PY" -m pip --version | cut -d' ' -f2)" != "${PIP_PIN#pip==}" ]]; then
        if [[ "$WHEELHOUSE" == none ]] || ! "${PIP[@]}" install --progress-bar off --no-index \
                --find-links "$WHEELHOUSE" "$PIP_PIN" >"$STATE/pip-self.log" 2>&1; then
            run_logged pip-self "${PIP[@]}" install --progress-bar off "$PIP_PIN"
        fi
    fi
    # The index's answers are not kept by pip's HTTP cache here, so every fresh clone (each CI run) would
    # download the ~200 MB again. Keep the pinned wheels in a wheelhouse outside the repo and install from it;
    # fetch from the index only what it lacks. HEXAPOD_WHEELHOUSE=none: straight from the index.
    if [[ "$WHEELHOUSE" == none ]]; then
        say "pip install -r requirements.txt (from the index: a minute or two)"
        run_logged pip "${PIP[@]}" install --progress-bar off -r "$ROOT/requirements.txt"
    elif "${PIP[@]}" install --progress-bar off --no-index --find-links "$WHEELHOUSE" -r "$ROOT/requirements.txt" \
            >"$STATE/pip.log" 2>&1; then
        say "pip install -r requirements.txt (from the wheelhouse $WHEELHOUSE)"
    else
        say "pip download of the pinned wheels into $WHEELHOUSE (a minute or two), then install"
        mkdir -p "$WHEELHOUSE"
        run_logged pip-download "${PIP[@]}" download --progress-bar off -d "$WHEELHOUSE" -r "$ROOT/requirements.txt"
        run_logged pip "${PIP[@]}" install --progress-bar off --no-index --find-links "$WHEELHOUSE" -r "$ROOT/requirements.txt"
    fi
    run_logged pip-check "$PY" -m pip check
    say "  pip done in $((SECONDS - t)) s"

    # 3. The wheels' exported CMake targets name their build machine's Python (/opt/python/cp311-cp311).
    # Point them at this venv's Python include dir and numpy's. Idempotent (only files still naming /opt/python).
    PY_INC="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
    NP_INC="$("$PY" -c 'import numpy; print(numpy.get_include())')"
    [[ -f "$PY_INC/Python.h" ]] || die "no Python.h in $PY_INC (the Python headers are needed to build msg_defs/)"
    mapfile -t patch < <(grep -rlF '/opt/python/cp311-cp311' "$VENV"/share/*/cmake 2>/dev/null || true)
    if ((${#patch[@]})); then
        say "patching /opt/python/cp311-cp311 paths in ${#patch[@]} cmake files under .venv/share"
        sed -i \
            -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#${NP_INC}#g" \
            -e "s#/opt/python/cp311-cp311/include/python3.11#${PY_INC}#g" \
            "${patch[@]}"
        if left="$(grep -rlF '/opt/python/cp311-cp311' "$VENV"/share/*/cmake 2>/dev/null)"; then
            say "warning: still naming /opt/python/cp311-cp311 after the patch: $left"
        fi
    fi
    stamp_set req "$KEY_REQ"
fi

# 4. msg_defs/ -> hexapod_msgs in the venv prefix
if ! stamp_ok msg "$KEY_MSG"; then
    rm -f "$STATE/msg"
    BUILD="$STATE/build/hexapod_msgs"
    # remove what an earlier build installed (a message that was deleted must not linger)
    if [[ -f "$BUILD/install_manifest.txt" ]]; then
        xargs -d '\n' rm -f <"$BUILD/install_manifest.txt" || true
    fi
    rm -rf "$BUILD"
    say "building msg_defs/ (hexapod_msgs) with cmake into .venv (about a minute on 2 cores)"
    t=$SECONDS
    run_logged cmake-configure cmake -S "$ROOT/msg_defs" -B "$BUILD" \
        -DCMAKE_INSTALL_PREFIX="$VENV" -DCMAKE_PREFIX_PATH="$VENV" \
        -DPython3_EXECUTABLE="$VENV/bin/python3" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
    run_logged cmake-build cmake --build "$BUILD" -j"$(nproc 2>/dev/null || echo 2)"
    run_logged cmake-install cmake --install "$BUILD"
    run_logged msg-import "$PY" -c 'import hexapod_msgs.msg, hexapod_msgs.srv; hexapod_msgs.msg.SampleBlock(); hexapod_msgs.srv.PlanMotion.Request()'
    say "  hexapod_msgs built in $((SECONDS - t)) s"
    stamp_set msg "$KEY_MSG"
fi

# 5. hexapod_ros itself, editable. Without build isolation, so the pinned setuptools builds it (and no index
# access is needed). pip writes the hexapod-* console scripts to .venv/bin; the node executables (planner, daq, ...)
# are left out of a wheel (setup.py) and run as `python -m hexapod_ros.nodes.<node>` here. setup.cfg's
# [develop]/[install] script directories (the ROS lib/hexapod_ros layout for colcon) apply to colcon only.
if ! stamp_ok pkg "$KEY_PKG"; then
    rm -f "$STATE/pkg"
    say "pip install -e . (hexapod_ros)"
    rm -rf "$ROOT"/hexapod_ros.egg-info
    run_logged pip-editable "$PY" -m pip install --disable-pip-version-check --no-build-isolation --no-deps -e "$ROOT"
    [[ -x "$VENV/bin/hexapod-plan" ]] || die "console script .venv/bin/hexapod-plan missing after pip install -e ."
    [[ ! -e "$VENV/bin/planner" ]] || die ".venv/bin/planner after pip install -e .: node executables belong in lib/hexapod_ros"
    stamp_set pkg "$KEY_PKG"
fi

say "ready in $((SECONDS - T0)) s: source scripts/env.sh (or use scripts/test.sh)"
