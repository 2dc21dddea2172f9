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
# noisy rooms average up to 16 sweeps per arm configuration: ~15 s of CPU per trial (~25 min here)
$RH eval --scenario noisy --trials "${NOISY_TRIALS:-200}" --jobs 2 --seed 1 --planner fast --out "$OUT/noisy-fast"
# the paper's planner takes ~15x longer per trial (about 30 min for each 1000 here), ~10x more again on
# polygons, and in noisy rooms its 36 orientations a scan, each averaged over 16 sweeps, make minutes a
# trial: those two get PAPER_POLYGON_TRIALS / PAPER_NOISY_TRIALS (20 / 10 by default)
P=${PAPER_TRIALS:-1000}
$RH eval --scenario fixed --trials "$P" --jobs 2 --seed 1 --planner paper --out "$OUT/fixed-paper"
$RH eval --scenario random --trials "$P" --jobs 2 --seed 1 --planner paper --out "$OUT/random-paper"
$RH eval --scenario polygon --trials "${PAPER_POLYGON_TRIALS:-20}" --jobs 2 --seed 1 --planner paper --out "$OUT/polygon-paper"
$RH eval --scenario noisy --trials "${PAPER_NOISY_TRIALS:-10}" --jobs 2 --seed 1 --planner paper --out "$OUT/noisy-paper"
