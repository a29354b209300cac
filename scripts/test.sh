#!/usr/bin/env bash
# Set up (.[test,browser,dask]), check the types (mypy) and run the test suite, what CI runs. Slow
# studies are excluded; run them with: .venv/bin/pytest -m slow. Arguments go to pytest.
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test || exit 1
echo "pdimpact tests: the suite takes about 8-13 min on 2 cores (more on a machine busy with other work;" \
     "a fresh machine adds the first kernel compile)" >&2
# the types first (seconds; pyproject.toml [tool.mypy]): a type error fails the run before the tests start
.venv/bin/python -m mypy || exit 1  # engine, pdimpact and service (pyproject.toml [tool.mypy] files)
.venv/bin/python -m pytest -m "not slow" "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit $rc
