#!/usr/bin/env bash
# Set up and run the test suite (slow studies are excluded; run them with: .venv/bin/pytest -m slow).
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || exit 1
.venv/bin/python -m pytest -m "not slow" "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit $rc
