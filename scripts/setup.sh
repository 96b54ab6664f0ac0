#!/usr/bin/env bash
# Idempotent set-up: a libLLVM >= 16 for Dr.Jit's LLVM backend, a virtual environment, the package.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"

have_llvm() {
    # Dr.Jit 1.5 needs libLLVM >= 16 (Debian's 14/15 crash it).
    "$PYTHON" - <<'PY'
import sys
sys.path.insert(0, "nlvrl")
from _llvm import find_libllvm
sys.exit(0 if find_libllvm() else 1)
PY
}

if ! have_llvm; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: no libLLVM >= 16 found; installing Debian's libllvm19"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19
    else
        echo "setup: no libLLVM >= 16 found. Run as root:  apt-get update && apt-get install -y libllvm19" >&2
        exit 1
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
stamp="$VENV/.nlvrl-installed"
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    "$VENV/bin/pip" install -q --upgrade pip
    "$VENV/bin/pip" install -q -e ".[test]"
    echo "$want" > "$stamp"
fi
