#!/usr/bin/env bash
# An evaluation sweep on Slurm: `eval --shard I/N` as an array job of N tasks (one CPU each), then
# `merge` once they all succeeded, into OUT/TASK.json and OUT/TASK.md (and the liver's plot), the
# same files one unsharded `eval` writes. Each shard writes OUT/shard-I/; logs go to OUT/logs/. The
# task is the carotid scan unless the options name one (`--task liver`).
#
#   deploy/slurm/sweep.sh N OUT [eval options ...]
#   deploy/slurm/sweep.sh 50 /shared/out/eval --methods ultradp,vs,bc --trials 100
#   deploy/slurm/sweep.sh 25 /shared/out/liver --task liver --trials 100
#
# OUT must be on storage every node sees. SONODOJO_HEADLESS names the binary (default
# target/release/sonodojo-headless, built with `cargo build --release -p sonodojo-headless`);
# SONODOJO_SLURM_WAIT=1 waits for the merge before returning; SBATCH_PARTITION etc. work as usual.
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 SHARDS OUT [eval options ...]" >&2
    exit 2
fi
shards=$1
out=$2
shift 2
case "$shards" in
    '' | *[!0-9]* | 0) echo "error: SHARDS must be a whole number above 0, not \`$shards\`" >&2; exit 2 ;;
esac
bin=$(realpath "${SONODOJO_HEADLESS:-target/release/sonodojo-headless}")
[ -x "$bin" ] || { echo "error: $bin is not built (cargo build --release -p sonodojo-headless)" >&2; exit 1; }
mkdir -p "$out/logs"
out=$(realpath "$out")
task=(--task carotid)
for a in "$@"; do case "$a" in --task | --task=*) task=() ;; esac; done
eval_args=$(printf ' %q' "${task[@]}" "$@")
array=$(sbatch --parsable --job-name=sonodojo-eval --array="0-$((shards - 1))" --cpus-per-task=1 \
    --output="$out/logs/shard-%a.out" \
    --wrap="$(printf '%q' "$bin") eval$eval_args --quiet \
        --shard \$SLURM_ARRAY_TASK_ID/$shards --out $(printf '%q' "$out")/shard-\$SLURM_ARRAY_TASK_ID")
dirs=$(for i in $(seq 0 $((shards - 1))); do printf ' %q' "$out/shard-$i"; done)
wait=()
[ "${SONODOJO_SLURM_WAIT:-0}" = 1 ] && wait=(--wait)
merge=$(sbatch --parsable --job-name=sonodojo-merge --dependency="afterok:$array" \
    --output="$out/logs/merge.out" "${wait[@]}" \
    --wrap="$(printf '%q' "$bin") merge$dirs --out $(printf '%q' "$out")")
echo "submitted: shards as array job $array, the merge as job $merge (logs in $out/logs)"
