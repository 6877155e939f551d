#!/usr/bin/env bash
# The README's figures, made by the project's own commands: `hnav run` (through the ROS graph, recorded)
# and `hnav experiment` (5 seeds) per environment, then `hnav figures` with the experiment's band.
# Usage: tools/readme_figures.sh [ENV ...]   (default: two_room horseshoe depot; about 1 minute each)
# `depot` is the public Nav2 depot map (config/maps/nav2/, goal 1,1, stars drawn with --seed 0); its figures
# are copied as docs/figures/depot_*.png.
set -euo pipefail
cd "$(dirname "$0")/.."
envs=("${@:-two_room}")
[ $# -eq 0 ] && envs=(two_room horseshoe depot)
for env in "${envs[@]}"; do
    run=runs/readme-$env exp=runs/readme-exp-$env
    rm -rf "$run" "$exp"
    where=(--env "$env") prefix=
    if [ "$env" = depot ]; then
        where=(--map config/maps/nav2/depot.yaml --goal 1,1) prefix=depot_
    fi
    ./hnav run "${where[@]}" --name "readme-$env" --quiet --no-figures
    ./hnav experiment "${where[@]}" --trials 300 --seeds 0,1,2,3,4 --headless --out "$exp" >/dev/null
    ./hnav figures "$run" --seeds "$exp"
    mkdir -p docs/figures
    for f in "$run"/figures/*.png; do cp "$f" "docs/figures/$prefix$(basename "$f")"; done
done
ls -l docs/figures
