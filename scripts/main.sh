#!/usr/bin/env bash
# The README's main job: install everything, build and certify the reference scenario, summarise it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
setsynth build data/paper_fig3.yaml -o out/paper_fig3.families.h5 "$@"
setsynth inspect out/paper_fig3.families.h5
