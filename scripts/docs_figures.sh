#!/usr/bin/env bash
# The scenario figures of the docs site (docs/figures/scenarios/): one baseline
# episode per built-in scenario, seed 0, drawn by the project's own `uav-subsume
# render`; the top view of each, and the task-activity chart of `paper`.
# Run from the repository root with the package installed: bash scripts/docs_figures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/figures/scenarios
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$out"
for s in paper paper_single city city_single trap geojson manhattan; do
    uav-subsume render --scenario "$s" --seed 0 --out "$tmp" --formats png \
        --animation none
    cp "$tmp/${s}_seed0_top_view.png" "$out/"
done
cp "$tmp/paper_seed0_activity.png" "$tmp/paper_seed0_time_series.png" "$out/"
