#!/usr/bin/env bash
# The README's main job: set up the project venv (.venv/), build and certify the reference
# scenario, fly the mission, write the run file and the figure, and summarise both files.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
.venv/bin/setsynth build data/paper_fig3.yaml -o out/paper_fig3.families.h5
.venv/bin/setsynth run data/paper_fig3.yaml --families out/paper_fig3.families.h5 -o out/paper_fig3.run.h5 \
  --plot out/paper_fig3.png "$@"
.venv/bin/setsynth inspect out/paper_fig3.families.h5
.venv/bin/setsynth inspect out/paper_fig3.run.h5
