#!/usr/bin/env bash
# The 3D Monte-Carlo table: planner fast over the 3D scenarios (and at 48 kHz), the paper's planner beside it.
# Usage: bash bench/montecarlo3d.sh [OUT_DIR]   (then python bench/table.py OUT_DIR for the table)
set -euo pipefail
OUT=${1:-out/eval3d}
RH=${RH:-roomhear}
N=${TRIALS:-1000}
$RH eval --scenario fixed3d --trials "$N" --jobs 2 --seed 1 --planner fast --out "$OUT/fixed3d-fast"
$RH eval --scenario random3d --trials "$N" --jobs 2 --seed 1 --planner fast --out "$OUT/random3d-fast"
$RH eval --scenario random3d --trials "$N" --jobs 2 --seed 1 --planner fast --fs 48000 --out "$OUT/random3d-48k-fast"
$RH eval --scenario polygon3d --trials "${POLYGON_TRIALS:-200}" --jobs 2 --seed 1 --planner fast --out "$OUT/polygon3d-fast"
$RH eval --scenario noisy3d --trials "${NOISY_TRIALS:-200}" --jobs 2 --seed 1 --planner fast --out "$OUT/noisy3d-fast"
# the paper's planner as the paper wrote it (--closure paper: Theorem 1 alone); PAPER_TRIALS=0 leaves it out
P=${PAPER_TRIALS:-200}
if [ "$P" -gt 0 ]; then
  $RH eval --scenario fixed3d --trials "$P" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/fixed3d-paper"
  $RH eval --scenario random3d --trials "$P" --jobs 2 --seed 1 --planner paper --closure paper --out "$OUT/random3d-paper"
fi
