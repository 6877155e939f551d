#!/usr/bin/env bash
# The README's figures, made by the project's own commands: `hnav run` (through the ROS graph, recorded)
# and `hnav experiment` (5 seeds) per environment, then `hnav figures` with the experiment's band.
# Usage: tools/readme_figures.sh [ENV ...]   (default: two_room horseshoe; about 1 minute per environment)
set -euo pipefail
cd "$(dirname "$0")/.."
envs=("${@:-two_room}")
[ $# -eq 0 ] && envs=(two_room horseshoe)
for env in "${envs[@]}"; do
    run=runs/readme-$env exp=runs/readme-exp-$env
    rm -rf "$run" "$exp"
    ./hnav run --env "$env" --name "readme-$env" --quiet --no-figures
    ./hnav experiment --env "$env" --trials 300 --seeds 0,1,2,3,4 --headless --out "$exp" >/dev/null
    ./hnav figures "$run" --seeds "$exp"
    mkdir -p docs/figures
    cp "$run"/figures/*.png docs/figures/
done
ls -l docs/figures
