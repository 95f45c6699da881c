#!/usr/bin/env bash
# One entry point for a fresh Debian machine with Python 3.11:
#   bash run.sh serve [studio serve options]   install what is missing, then run the studio
#   bash run.sh test  [pytest options]         install what is missing, then run the test suite
#   bash run.sh setup                          install only
# Installs Debian packages (EGL/Mesa for headless MuJoCo rendering, Chromium for the browser
# tests) when they are missing, and a virtual environment in .venv with the CPU build of torch.
set -euo pipefail
cd "$(dirname "$0")"

APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri chromium)
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
TORCH_VERSION=2.13.0

log() { printf '[run.sh] %s\n' "$*" >&2; }

install_system_packages() {
    local missing=()
    for pkg in "${APT_PACKAGES[@]}"; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
    done
    "$PYTHON" -m venv --help >/dev/null 2>&1 || missing+=(python3-venv)
    [ ${#missing[@]} -eq 0 ] && return
    local sudo=""
    [ "$(id -u)" -ne 0 ] && sudo="sudo"
    log "installing Debian packages: ${missing[*]}"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}" >/dev/null
}

install_python_packages() {
    if [ ! -x .venv/bin/python ]; then
        log "creating .venv with $("$PYTHON" --version)"
        "$PYTHON" -m venv .venv
    fi
    # torch first and pinned: a looser requirement with no torch installed pulls a multi-GB CUDA build
    if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
        log "installing torch==$TORCH_VERSION (CPU)"
        .venv/bin/pip install -q "torch==$TORCH_VERSION"
    fi
    if [ ! -f .venv/.installed ] || [ pyproject.toml -nt .venv/.installed ]; then
        log "installing the studio and its test dependencies"
        .venv/bin/pip install -q -e '.[test]'
        touch .venv/.installed
    fi
}

setup() { install_system_packages; install_python_packages; }

cmd=${1:-help}
[ $# -gt 0 ] && shift
export MUJOCO_GL=${MUJOCO_GL:-egl}
case "$cmd" in
    setup) setup ;;
    serve) setup; exec .venv/bin/studio serve "$@" ;;
    test)  setup; exec .venv/bin/python -m pytest -q "$@" ;;
    *) echo "usage: bash run.sh serve|test|setup [args]" >&2; exit 2 ;;
esac
