#!/usr/bin/env bash
# The 96 x 72 final refiners of the pose README's session-51 and session-52 rows (EXPERIMENTS.md, "A final
# refiner at 96 x 72 trained on small residuals" and "The last iteration's translation from the 96 x 72
# network"), after u4_3500.sh and ns_1600.sh (NS4_1600's four seeds):
#
#     bash benchmarks/recipes/final_96.sh [RUNS]      # RUNS defaults to build/runs
#
# PL96: W05d at 21 600 fine-tuned on build/big at a 96 x 72 crop, one render-and-compare pass per
# sample from ground truth perturbed by 5 deg / 4 mm / 2 % depth (the size of what two iterations
# leave), 6000 steps (about 0.3-0.5 s each on one core). PN96: PL96 at 3000 fine-tuned on NeRF
# renders of build/default, 4000 steps (0.7-1.1 s each). At estimation the last of the 3 iterations
# takes its translation (image-plane offset, depth ratio) from PL96 (or PN96) and its rotation from
# the 64 x 48 refiner, each from its own crop (session 52):
#
#     nerfpose pose estimate ... --refiner U4_3500 --final-translation-refiner PL96_s6000 --mirror-average
#
# (session 51's mean of the two updates: --final-refiner U4_3500 PL96_s4500)
#
# Resumable as the other recipes (lib.sh's leg).
set -euo pipefail
cd "$(dirname "$0")/../.."

RUNS=${1:-build/runs}
BIN=.venv/bin
# shellcheck source=lib.sh
. benchmarks/recipes/lib.sh

main() {
    require "run benchmarks/recipes/u4_3500.sh and ns_1600.sh first" "$RUNS/W05d_s21600/checkpoint.pt" \
        "$RUNS/U4_3500/checkpoint.pt" "$RUNS/NS4_1600/checkpoint.pt" build/big/dataset.json build/default/nerf/index.json
    SMALL="--train-iterations 1 --rot-noise 5 --xy-noise 0.004 --depth-noise 0.02"
    PL="--init $RUNS/W05d_s21600 --crop 96 72 --warmup-steps 50 --weight-decay 0.5 --batch-size 16
        --source scenes --lr 1e-4 --lr-decay-steps 2000 --lr-decay 0.1 --seed 22 $SMALL"
    leg mesh PL96 3000 build/big "$PL"
    PN="--init $RUNS/PL96_s3000 --lr 1e-4 --warmup-steps 50 --source scenes --batch-size 16
        --lr-decay-steps 2000 --lr-decay 0.3 --seed 7 $SMALL"
    (leg mesh PL96 4500 build/big "$PL"; leg mesh PL96 6000 build/big "$PL") & a=$!
    (leg nerf PN96 2400 build/default "$PN"; leg nerf PN96 4000 build/default "$PN") & b=$!
    wait "$a"; wait "$b"
    # Recorded (session 52), benchmark's draws, mirror average: mesh 4.67 deg / 0.494 cm, 5.67 deg /
    # 0.233 cm; NeRF (NS4_1600, translation by PN96) 5.05 / 0.475, 6.43 / 0.229.
    bench_a "$RUNS/U4_3500" "$RUNS/U4_3500_final96_pose.json" mesh --mirror-average \
        --final-translation-refiner "$RUNS/PL96_s6000"
    bench_a "$RUNS/NS4_1600" "$RUNS/NS4_1600_final96_pose.json" nerf --mirror-average \
        --final-translation-refiner "$RUNS/PN96_s4000"
}
main "$@"; exit
