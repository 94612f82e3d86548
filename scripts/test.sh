#!/usr/bin/env bash
# The README's test command (and CI's): set up the project venv, then run, all inside .venv/,
#   ruff check, the type checker (mypy, scripts/typecheck.sh), the default tests, the slow tests.
# Every step runs; the exit status is non-zero if any of them failed.
#   bash scripts/test.sh            everything
#   bash scripts/test.sh --quick    without the slow tests
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || exit 1

quick=0
if [ "${1:-}" = "--quick" ]; then quick=1; fi
failed=()

step() {                                             # step NAME COMMAND...
  local name="$1"; shift
  echo "== $name" >&2
  "$@"
  local rc=$?
  if [ "$name" = "pytest -m slow" ] && [ "$rc" -eq 5 ]; then rc=0; fi   # 5: no slow test collected
  if [ "$rc" -ne 0 ]; then failed+=("$name (exit $rc)"); fi
}

step "ruff" .venv/bin/ruff check .
step "mypy" bash scripts/typecheck.sh
step "pytest" .venv/bin/python -m pytest -q
if [ "$quick" -eq 0 ]; then
  step "pytest -m slow" .venv/bin/python -m pytest -q -m slow
fi

if [ "${#failed[@]}" -gt 0 ]; then
  echo "FAILED: ${failed[*]}" >&2
  exit 1
fi
echo "all checks passed" >&2
