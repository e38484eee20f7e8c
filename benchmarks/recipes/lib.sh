# Shared by the recipes in this folder (sourced, not run). The caller sets RUNS (the runs' folder)
# and BIN (the virtual environment's bin/).
#
# One torch thread per training: a one-thread run is deterministic on one machine (session 34), and
# the recipes run two trainings side by side on the 2-core machines.

# train RENDERER OPTIONS...: one `pose train --stage refiner` call.
train() {
    local renderer=$1; shift
    OMP_NUM_THREADS=1 "$BIN/nerfpose" pose train --stage refiner --renderer "$renderer" --threads 1 --quiet "$@"
}

# leg RENDERER RUN STEP DATASET "FIRST_OPTIONS" ["RESUME_OPTIONS"]: train RUN on DATASET to STEP,
# keep a copy RUN_s<STEP>. Resumable: a rerun goes on from RUN's last checkpoint (at most 100 steps
# old), and a finished milestone (RUN_s<STEP> present) is skipped.
leg() {
    local renderer=$1 run=$2 step=$3 data=$4 first=$5 again=${6:-}
    if [ -d "$RUNS/${run}_s$step" ]; then return; fi
    if [ -d "$RUNS/$run" ] && [ ! -f "$RUNS/$run/checkpoint.pt" ]; then rm -rf "${RUNS:?}/$run"; fi
    echo "$(date +%T) $run: to step $step" >&2
    if [ -f "$RUNS/$run/checkpoint.pt" ]; then
        # shellcheck disable=SC2086  # the option strings are word lists
        train "$renderer" --dataset "$data" --out "$RUNS/$run" --resume $again --steps "$step" >> "$RUNS/$run.log" 2>&1
    else
        # shellcheck disable=SC2086
        train "$renderer" --dataset "$data" --out "$RUNS/$run" $first --steps "$step" >> "$RUNS/$run.log" 2>&1
    fi
    cp -r "$RUNS/$run" "$RUNS/${run}_s$step"
}

# bench_a RUN OUT.json RENDERER [OPTIONS...]: benchmark (a) of RUN on build/default's `test`, the
# benchmark's 4 draws, one thread, per-draw errors kept for benchmarks/pose_compare.py.
bench_a() {
    local run=$1 out=$2 renderer=$3; shift 3
    local nerf=()
    if [ "$renderer" = nerf ]; then nerf=(--nerf-refiner "$run"); fi
    OMP_NUM_THREADS=1 "$BIN/python" benchmarks/pose.py --dataset build/default --refiner "$run" "${nerf[@]}" \
        --renderers "$renderer" --parts a --draws 4 --threads 1 --per-draw "$@" --out "$out"
}

# require HINT FILE...: stop at once (exit 2), before any training, with a line naming the first
# FILE that is missing and what makes it (HINT).
require() {
    local hint=$1 need; shift
    for need in "$@"; do
        if [ ! -f "$need" ]; then
            echo "$(basename "$0"): $need is missing: $hint" >&2
            exit 2
        fi
    done
}
