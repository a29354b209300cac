#!/usr/bin/env bash
# Set up, warm the compiled-kernel cache, and start the job service on 127.0.0.1:8000.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/pdimpact serve "$@"
