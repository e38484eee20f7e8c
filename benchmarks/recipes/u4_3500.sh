#!/usr/bin/env bash
# Rebuild U4_3500, the mesh refiner of the pose README's table, from scratch on a fresh machine.
#
#     make dataset && bash benchmarks/recipes/u4_3500.sh [RUNS]      # RUNS defaults to build/runs
#
# The commands are EXPERIMENTS.md's (sessions 37-42), one torch thread per training: a one-thread
# run is deterministic on one machine, and on the machine type of the record it repeated a recorded
# run to the printed digit (session 34). On another CPU it does not: on a 2-core AMD EPYC with
# AVX-512 (session 47) W05 at 1600 steps is 13.9 deg / 1.52 cm, 18.5 deg / 0.76 cm against the
# record's 14.8 / 1.46, 18.5 / 0.73 (torch held to AVX2: 14.1 / 1.45, 17.9 / 0.79), the spread of
# two seeds, so the lineage rebuilt there is a new draw of the recipe, not the recorded networks.
# Every leg is resumable: run the script again after a kill and it goes on from each run's last
# checkpoint (at most 100 steps old); finished milestones are kept as RUN_s<step> copies and
# skipped. Cost on 2 cores: W05d's 21 600 steps at 0.6-1.05 s each by machine (3.6-6.3 h on one
# core; meanwhile the other core builds build/big, 36-40 min, then trains the objects' NeRFs,
# about 25 min), then the four fine-tunes of 3500 steps two at a time (about 1.2 s per step on the
# slower machine, 2 x 70 min), then the soup and the benchmark (a) on `test` (about 1 min).
set -euo pipefail
cd "$(dirname "$0")/../.."

RUNS=${1:-build/runs}
BIN=.venv/bin
if [ ! -f build/default/dataset.json ]; then
    echo "u4_3500.sh: build/default/dataset.json is missing: run 'make dataset' first" >&2
    exit 2
fi
mkdir -p "$RUNS"

# shellcheck source=lib.sh
. benchmarks/recipes/lib.sh

build_big() {
    # The 1200 training scenes and the 30-scene val split of sessions 41-42, into a copy of build/default
    # (the build resumes: only train_pbr 600-1199 and val/ are rendered).
    if [ -f build/big/.u4_built ]; then return; fi
    sed 's/^    count: 600 .*/    count: 1200/' manifests/default.yaml > build/bigval.yaml
    printf '  - <<: *train_pbr\n    split: val\n    count: 30\n' >> build/bigval.yaml
    [ -d build/big ] || cp -r build/default build/big
    "$BIN/nerfpose" dataset build build/bigval.yaml --out build/big --workers 1 > "$RUNS/build_big.log" 2>&1
    touch build/big/.u4_built
}

# W05: R18L's command with weight decay 0.5 (session 37), to 10 000; W05d: the same run with its drop
# moved to 10 000 (session 38), to 21 600 (sessions 39-41).
W05="--backbone resnet18 --crop 64 48 --batch-size 16 --lr 3e-4 --warmup-steps 50
     --seed 1 --source scenes --loss-scale balanced --render-input rgb+normals --lr-decay-steps 12000
     --lr-decay 0.1 --weight-decay 0.5"
parent() {
    # W05_s1600 is a check, not a parent: recorded (session 37) 14.8 deg / 1.46 cm, 18.5 deg / 0.73 cm
    # on the record's machine type (see the header for another CPU).
    leg mesh W05 1600 build/default "$W05"
    leg mesh W05 10000 build/default "$W05"
    if [ ! -f "$RUNS/W05d/checkpoint.pt" ] && [ ! -d "$RUNS/W05d_s21600" ]; then
        rm -rf "${RUNS:?}/W05d" && cp -r "$RUNS/W05_s10000" "$RUNS/W05d"
    fi
    leg mesh W05d 21600 build/default "" "--lr-decay-steps 10000"
}

nerfs() {
    # The objects' NeRFs, for the NeRF fine-tunes of the README's NeRF rows (NU4...; about 25 min on one
    # core). Not used by U4_3500 itself: they only take the core that build_big frees. A rerun skips
    # the NeRFs that are up to date.
    OMP_NUM_THREADS=1 "$BIN/nerfpose" nerf train-all --dataset build/default --workers 1 --threads 1 \
        --steps 3000 --quiet > "$RUNS/nerfs.log" 2>&1
}

# The whole run is one function, called on the script's last line, so that bash has read all of it
# before it starts: an edit to this file while it runs does not change what runs.
main() {
    { build_big && nerfs; } &
    big_pid=$!
    parent
    wait "$big_pid"

    # The four fine-tunes on the 1200 scenes (sessions 41-42), two at a time.
    FT="--init $RUNS/W05d_s21600 --warmup-steps 50 --weight-decay 0.5 --batch-size 16
        --source scenes"
    F12="$FT --lr 3e-5"                                            # F12, F12c
    F12H="$FT --lr 1e-4 --lr-decay-steps 2000 --lr-decay 0.1"      # F12h, F12d
    leg mesh F12 3500 build/big "$F12 --seed 21" & a=$!
    leg mesh F12h 3500 build/big "$F12H --seed 22" & b=$!
    wait "$a"; wait "$b"
    leg mesh F12c 3500 build/big "$F12 --seed 23" & a=$!
    leg mesh F12d 3500 build/big "$F12H --seed 24" & b=$!
    wait "$a"; wait "$b"

    if [ ! -f "$RUNS/U4_3500/checkpoint.pt" ]; then
        "$BIN/nerfpose" pose soup --out "$RUNS/U4_3500" \
            "$RUNS/F12_s3500" "$RUNS/F12h_s3500" "$RUNS/F12c_s3500" "$RUNS/F12d_s3500"
    fi
    # Recorded (session 42): glass 5.03 deg / 0.626 cm, metal 6.77 deg / 0.214 cm after 3 iterations.
    bench_a "$RUNS/U4_3500" "$RUNS/U4_3500_pose.json" mesh
    # and with the mirror average (session 48), which the record predates
    bench_a "$RUNS/U4_3500" "$RUNS/U4_3500_mirror_pose.json" mesh --mirror-average
}

main "$@"; exit
