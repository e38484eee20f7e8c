#!/usr/bin/env bash
# Rebuild NS_1600, the NeRF refiner of session 43 (EXPERIMENTS.md): U4_3500 fine-tuned on NeRF
# renders with two seeds, the two runs averaged at 1600 steps, then benchmark (a) with the NeRF
# renderer, plain and with the mirror average.
#
#     bash benchmarks/recipes/u4_3500.sh && bash benchmarks/recipes/ns_1600.sh [RUNS]
#
# Needs U4_3500 (benchmarks/recipes/u4_3500.sh) and the objects' NeRFs in build/default/nerf (the
# same recipe trains them). Cost on 2 cores: the two fine-tunes side by side, 1.2-2.1 s per step each
# by machine (session 49: 1600 steps in 31 min; session 44: 56 min), then the two benchmarks,
# 1-2.5 min each. Resumable like u4_3500.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."

RUNS=${1:-build/runs}
BIN=.venv/bin
# shellcheck source=lib.sh
. benchmarks/recipes/lib.sh

main() {
    require "run benchmarks/recipes/u4_3500.sh first" "$RUNS/U4_3500/checkpoint.pt" build/default/nerf/index.json
    NU="--init $RUNS/U4_3500 --lr 1e-4 --warmup-steps 50 --source scenes --batch-size 16
        --lr-decay-steps 2000 --lr-decay 0.3"
    leg nerf NU4 1600 build/default "$NU --seed 7" & a=$!
    leg nerf NU4b 1600 build/default "$NU --seed 8" & b=$!
    wait "$a"; wait "$b"
    if [ ! -f "$RUNS/NS_1600/checkpoint.pt" ]; then
        "$BIN/nerfpose" pose soup --out "$RUNS/NS_1600" "$RUNS/NU4_s1600" "$RUNS/NU4b_s1600"
    fi
    # Recorded (session 43): glass 5.12 deg / 0.825 cm, metal 8.06 deg / 0.223 cm after 3 iterations.
    bench_a "$RUNS/NS_1600" "$RUNS/NS_1600_pose.json" nerf
    bench_a "$RUNS/NS_1600" "$RUNS/NS_1600_mirror_pose.json" nerf --mirror-average
}

main "$@"; exit
