#!/usr/bin/env bash
# Type-check the package as it is installed: runtime/, campaign/ and cli/ are setsynth.runtime,
# setsynth.campaign and setsynth.cli (pyproject's package-dir), which mypy cannot read from an
# editable install. A temporary tree of symbolic links gives it that layout; reported paths are
# mapped back to the source files. Settings: [tool.mypy] in pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"
MYPY="${MYPY:-$ROOT/.venv/bin/mypy}"
tree="$(mktemp -d)"
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/setsynth"
for entry in setsynth/*; do
  case "$entry" in *__pycache__) continue ;; esac
  ln -s "$ROOT/$entry" "$tree/setsynth/"
done
for sub in runtime campaign cli; do ln -s "$ROOT/$sub" "$tree/setsynth/$sub"; done
cd "$tree"
"$MYPY" --config-file "$ROOT/pyproject.toml" --cache-dir "$ROOT/.mypy_cache" -p setsynth "$@" \
  | sed -e 's#^setsynth/runtime/#runtime/#' -e 's#^setsynth/campaign/#campaign/#' -e 's#^setsynth/cli/#cli/#'
