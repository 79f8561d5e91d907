#!/usr/bin/env bash
# Set up everything canfield_ros needs on a fresh machine; quick when already done.
#   - system tools the test tiers use (ip, unshare, can-utils, modprobe), when root;
#   - $REPO/.venv with Python 3.11, requirements.txt and `pip install -e .`.
# A stamp in .venv holds a hash of the inputs; when it matches, pip is skipped.
# Set CANFIELD_FORCE_SETUP=1 to reinstall anyway.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$REPO/.venv"
STAMP="$VENV/.canfield-setup-stamp"
log() { echo "setup_env: $*" >&2; }
die() { log "error: $*"; exit 1; }

# --- system packages (command -> Debian package) --------------------------------------
ensure_system_tools() {
    local -a missing=()
    command -v ip >/dev/null 2>&1 || missing+=(iproute2)
    command -v unshare >/dev/null 2>&1 || missing+=(util-linux)
    command -v candump >/dev/null 2>&1 || missing+=(can-utils)
    command -v modprobe >/dev/null 2>&1 || [[ -x /sbin/modprobe ]] || missing+=(kmod)
    ((${#missing[@]})) || return 0
    if [[ "$(id -u)" != 0 ]]; then
        log "warning: missing ${missing[*]} and not root: install them to run every test tier"
        return 0
    fi
    command -v apt-get >/dev/null 2>&1 || die "missing ${missing[*]} and no apt-get"
    log "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

# --- python ---------------------------------------------------------------------------
find_python() {
    local py
    for py in python3.11 python3; do
        if command -v "$py" >/dev/null 2>&1 &&
            [[ "$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" == 3.11 ]]; then
            command -v "$py"
            return 0
        fi
    done
    die "Python 3.11 is required (the ROS 2 Jazzy wheels are built for it); found: $(python3 --version 2>&1 || echo none)"
}

inputs_hash() {
    # Everything that changes what gets installed.
    {
        cat "$REPO/requirements.txt" "$REPO/setup.py" "$REPO/setup.cfg" "$REPO/package.xml" \
            "$REPO/scripts/setup_env.sh"
        echo "$VENV"
        "$VENV/bin/python" -c 'import sys; print(sys.version)' 2>/dev/null || echo no-python
    } | sha256sum | cut -d' ' -f1
}

venv_is_complete() {
    [[ "${CANFIELD_FORCE_SETUP:-}" != 1 ]] || return 1
    [[ -x "$VENV/bin/python" && -x "$VENV/bin/colcon" && -x "$VENV/bin/pytest" ]] || return 1
    # The editable install must still point at this checkout (a moved repo breaks it).
    [[ -x "$VENV/bin/canfield-kin" ]] || return 1
    [[ -f "$STAMP" && "$(cat "$STAMP")" == "$(inputs_hash)" ]]
}

pip_filtered() {
    # The machine's pip config lists local index folders that lack some projects; pip warns
    # about each one. Drop that noise, keep everything else, keep pip's exit status.
    local -a status
    "$VENV/bin/python" -m pip "$@" 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
    status=("${PIPESTATUS[@]}")
    return "${status[0]}"
}

main() {
    ensure_system_tools

    if venv_is_complete; then
        return 0
    fi

    local python
    python="$(find_python)"
    if [[ ! -x "$VENV/bin/python" ]] ||
        [[ "$("$VENV/bin/python" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" != 3.11 ]]; then
        log "creating $VENV with $python"
        rm -rf "$VENV"
        "$python" -m venv "$VENV"
    fi
    rm -f "$STAMP"
    log "installing requirements into $VENV"
    pip_filtered install -q -r "$REPO/requirements.txt" || die "pip install -r requirements.txt failed"
    log "installing canfield_ros (editable)"
    # --use-pep517: build an editable *wheel*, whose console scripts land in .venv/bin.
    # Without it pip falls back to `setup.py develop`, which obeys setup.cfg's
    # [develop] script_dir (meant for colcon) and hides them in .venv/lib/canfield_ros.
    # --no-build-isolation: the venv's pinned setuptools/wheel build it, nothing to fetch.
    pip_filtered install -q --use-pep517 --no-build-isolation --no-deps -e "$REPO" ||
        die "pip install -e . failed"
    [[ -x "$VENV/bin/canfield-kin" ]] || die "console scripts did not land in $VENV/bin"
    "$VENV/bin/python" -c 'import rclpy, can, numpy, yaml, std_msgs.msg' ||
        die "the venv cannot import rclpy/can/numpy/yaml"
    inputs_hash >"$STAMP"
    log "done"
}

# One setup at a time (run_tests.sh and run_demo.sh may start together).
mkdir -p "$VENV"
if command -v flock >/dev/null 2>&1; then
    exec 9>"$VENV/.setup.lock"
    flock 9
fi
main "$@"
