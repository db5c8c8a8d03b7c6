#!/bin/bash
# neuroflip-generate preset=small's wall time on an older revision and on this tree, back
# to back: a warm-up run of each (numba compiles REV's kernels into its worktree's cache),
# then N pairs in alternating order, one line a run. Each run writes to a fresh folder,
# removed after it.
#
#   bash scripts/generate_against.sh REV [N]   (from the repository root, after setup.sh)
#
# REV is checked out in a temporary worktree and imported through PYTHONPATH with this
# tree's .venv (its own conf/ comes with its package), as scripts/bench_against.sh does.
set -euo pipefail
rev=${1:?usage: bash scripts/generate_against.sh REV [N]}
n=${2:-1}
root=$(pwd)
py="$root/.venv/bin/python"
[ -x "$py" ] || { echo "no .venv here: run bash scripts/setup.sh first" >&2; exit 1; }
base=$(mktemp -d)/tree
git worktree add -q --detach "$base" "$rev"
trap 'git -C "$root" worktree remove --force "$base"' EXIT

one() {  # label src-dir
    local out t0 t1
    out=$(mktemp -d)
    t0=$(date +%s%N)
    (cd "$out" && PYTHONPATH="$2" "$py" -m neuroflip.apps.generate preset=small \
        output="$out/small.h5" hydra.run.dir="$out/run" > "$out/log" 2>&1) \
        || { echo "$1: neuroflip-generate failed:" >&2; tail -5 "$out/log" >&2; exit 1; }
    t1=$(date +%s%N)
    local ds=$(( (t1 - t0) / 100000000 ))  # (tenths of a second)
    printf '%-10s %5d.%d s  (%s UTC)\n' "$1" $((ds / 10)) $((ds % 10)) "$(date -u +%H:%M)"
    rm -rf "$out"
}
echo "warm-up (numba compiles both trees' kernels) ..."
one "warm $rev" "$base/src" > /dev/null
one "warm tree" "$root/src" > /dev/null
for i in $(seq 1 "$n"); do
    if [ $((i % 2)) -eq 1 ]; then
        one "$rev" "$base/src"; one "this tree" "$root/src"
    else
        one "this tree" "$root/src"; one "$rev" "$base/src"
    fi
done
