#!/usr/bin/env bash
# Set up ilkit on a fresh machine: FFmpeg shared libraries (for torchcodec video decoding), a Python 3.12
# virtual environment in .venv, and ilkit with its test extras. Safe to run again; fast when done already.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep 'libavutil\.so\.57' >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "[setup] installing FFmpeg shared libraries (apt)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4 >/dev/null
  else
    echo "[setup] warning: FFmpeg 5 shared libraries not found and cannot apt-get them; video decoding falls back to PyAV" >&2
  fi
fi

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for cand in python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python3.12" python3.13 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      PY=$cand; break
    fi
    # pyenv shims exist without an active version: ask pyenv for any installed 3.12
    if [ "$cand" = python3.12 ] && command -v pyenv >/dev/null 2>&1; then
      v=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12' | tail -n 1 || true)
      if [ -n "$v" ]; then PY="$(pyenv root)/versions/$v/bin/python3.12"; break; fi
    fi
  done
fi
[ -n "$PY" ] || { echo "[setup] error: Python >= 3.12 not found (set PYTHON=/path/to/python3.12)" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $PY"
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c 'import ilkit, lerobot, highway_env, pybullet, pytest' 2>/dev/null \
   || [ pyproject.toml -nt .venv/.ilkit-installed ]; then
  echo "[setup] installing ilkit and its dependencies into .venv (first time: several minutes)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test]"
  touch .venv/.ilkit-installed
fi
echo "[setup] ready: $(.venv/bin/python --version), $(.venv/bin/ilkit --version)"
