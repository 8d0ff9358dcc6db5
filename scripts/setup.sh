#!/usr/bin/env bash
# Create the project's virtual environment (.venv, ignored by git) and install the project with
# its test extra into it. Idempotent: with an unchanged pyproject.toml and a working venv it does
# nothing, so every command can start by calling it.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=.venv
STAMP="$VENV/.installed"
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$VENV/bin/python" -c "import ccfpg_envs, sb3_ccfpg" 2>/dev/null; then
  exit 0
fi

echo "setting up $VENV (a few minutes on a fresh machine)..."
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)
# PyPI's default torch wheel is a CUDA build of several GB. Where a CPU build of torch is
# reachable (this project's machines keep one on disk), take it first; the project's own
# requirement (torch>=2.3) is then already met. Elsewhere this finds nothing and the normal
# install below resolves torch as pip always does.
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  "${PIP[@]}" install "torch==2.13.0+cpu" 2>/dev/null || echo "no CPU build of torch 2.13.0 here; installing torch from the index"
fi
if ! "${PIP[@]}" install -e ".[test]" > "$VENV/install.log" 2>&1; then
  grep -v "^WARNING: Location" "$VENV/install.log" >&2
  exit 1
fi
"$VENV/bin/python" -c "import ccfpg_envs, sb3_ccfpg, torch"
echo "$want" > "$STAMP"
