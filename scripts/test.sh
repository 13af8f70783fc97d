#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the offline test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 SVT_LOG=1
exec .venv/bin/python -m pytest -q "$@"
