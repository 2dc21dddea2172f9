#!/usr/bin/env bash
# The Monte-Carlo table of the README: both planners over the four scenarios.
# Usage: bash bench/montecarlo.sh [OUT_DIR]   (each command prints its summary; see OUT_DIR/*/summary.json)
set -euo pipefail
OUT=${1:-out/eval}
RH=${RH:-roomhear}
# ours at full size: the compute target is these two runs together
time $RH eval --scenario fixed --trials 1000 --jobs 2 --seed 1 --planner fast --out "$OUT/fixed-fast"
time $RH eval --scenario random --trials 1000 --jobs 2 --seed 1 --planner fast --out "$OUT/random-fast"
$RH eval --scenario polygon --trials 200 --jobs 2 --seed 1 --planner fast --out "$OUT/polygon-fast"
# noisy rooms average up to 16 sweeps per arm configuration (in one request): ~2 s of CPU per trial
$RH eval --scenario noisy --trials "${NOISY_TRIALS:-200}" --jobs 2 --seed 1 --planner fast --out "$OUT/noisy-fast"
# L rooms and floor plans (issue 20): what they must show above all is no wrong map called a success
$RH eval --scenario lshape --trials "${LSHAPE_TRIALS:-50}" --jobs 2 --seed 1 --planner fast --out "$OUT/lshape-fast"
$RH eval --scenario floorplan --trials "${FLOORPLAN_TRIALS:-50}" --jobs 2 --seed 1 --planner fast --out "$OUT/floorplan-fast"
# the paper's planner takes ~10x longer per trial (about 35 min for each 1000 here), 30-36 s of CPU a
# trial on polygons and in noisy rooms (36 orientations a scan, up to 200 stops): 50-60 min for each 200
# the paper's planner as the paper wrote it (--closure paper: Theorem 1 alone), the reproduction
# (PAPER_TRIALS=0 leaves them out: their v0.1.0 tables stand, the paper planner's code unchanged since)
P=${PAPER_TRIALS:-1000}
if [ "$P" -gt 0 ]; then
  $RH eval --scenario fixed --trials "$P" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/fixed-paper"
  $RH eval --scenario random --trials "$P" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/random-paper"
  $RH eval --scenario polygon --trials "${PAPER_POLYGON_TRIALS:-200}" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/polygon-paper"
  $RH eval --scenario noisy --trials "${PAPER_NOISY_TRIALS:-200}" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/noisy-paper"
fi
