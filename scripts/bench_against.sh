#!/bin/bash
# A bench run alternately on an older revision and on this tree, N rounds, one line per
# run: how a change moves a ratio on a machine whose speed drifts between runs (each
# ratio is measured within one run; the alternation spreads the drift over both).
# MODE step (the default): the whole-step bench (neuroflip-bench task=nn_speed, the R = 80
# step ratio, nn_step_over_pcg_step_R80); MODE sim: the simulator's bench at R = 80 on
# two threads, no peers or reference kernels (non_pressure_over_solve_R80).
#
#   bash scripts/bench_against.sh REV [N] [step|sim]   (from the repository root, after setup.sh)
#
# BENCH_ARGS (the environment): more overrides for both trees' runs, e.g. frames=40.
# REV is checked out in a temporary worktree and imported through PYTHONPATH with this
# tree's .venv; numba compiles REV's kernels on its first run (its cache lies in the
# worktree), so that first round is a warm-up and is not printed.
set -euo pipefail
rev=${1:?usage: bash scripts/bench_against.sh REV [N] [step|sim]}
n=${2:-3}
mode=${3:-step}
case $mode in step|sim) ;; *) echo "MODE is step or sim, not $mode" >&2; exit 1 ;; esac
root=$(pwd)
py="$root/.venv/bin/python"
[ -x "$py" ] || { echo "no .venv here: run bash scripts/setup.sh first" >&2; exit 1; }
base=$(mktemp -d)/tree
runs=$(mktemp -d)
git worktree add -q --detach "$base" "$rev"
trap 'git -C "$root" worktree remove --force "$base"; rm -rf "$runs"' EXIT

one() {  # tree-label src-dir round
    if [ "$mode" = step ]; then
        PYTHONPATH="$2" "$py" -m neuroflip.apps.bench task=nn_speed 'nn_speed.resolutions=[]' \
            hydra.run.dir="$runs/$1_$3" ${BENCH_ARGS:-} 2>&1 | grep -E '^target: nn_step|whole step' || true
    else
        PYTHONPATH="$2" "$py" -m neuroflip.apps.bench 'resolutions=[80]' compare_kernels=false \
            'thread_counts=[2]' peer_systems=0 hydra.run.dir="$runs/$1_$3" ${BENCH_ARGS:-} 2>&1 \
            | grep -E '^target: non_pressure|non-pressure stages' || true
    fi
}
summary() {  # label, then the bench's two lines on stdin
    local out
    out=$(cat)
    if [ "$mode" = step ]; then
        echo "$1 $(grep -oE 'PCG [0-9.]+ \(solve [0-9.]+\), NN [0-9.]+ \(solve [0-9.]+\)' <<<"$out") \
$(grep -oE '= [0-9.]+ \(<= 0.8\) [a-z ]+' <<<"$out")"
    else
        echo "$1 $(grep -oE 'non-pressure stages [0-9.]+ ms vs PCG solve [0-9.]+ ms' <<<"$out") \
$(grep -oE '= [0-9.]+ \(<= 3\) [a-z ]+' <<<"$out")"
    fi
}
echo "warm-up (numba compiles $rev's kernels) ..."
one base "$base/src" 0 >/dev/null
for i in $(seq 1 "$n"); do
    one base "$base/src" "$i" | summary "$(git rev-parse --short "$rev")"
    one new "$root/src" "$i" | summary "this tree"
done
