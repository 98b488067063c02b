#!/usr/bin/env bash
# CI's check of the Slurm path, on the single-node cluster (local-cluster.sh): a small carotid sweep
# (the `hold` policy, 4 validation subjects, 1 s driven each) as 2 shards through `sbatch --array`,
# merged by a dependent job; then the same evaluation unsharded on this machine. The two must give the
# same trials, summaries and table. Usage: deploy/slurm/check.sh HEADLESS_BINARY WORK_DIR
set -euo pipefail
bin=$(realpath "$1")
work=$2
here=$(cd "$(dirname "$0")" && pwd)
rm -rf "$work"
mkdir -p "$work"
args=(--methods hold --split val --trials 4 --first-subject-seed 21 --max-s 1)
SONODOJO_HEADLESS="$bin" SONODOJO_SLURM_WAIT=1 "$here/sweep.sh" 2 "$work/slurm" "${args[@]}"
"$bin" eval --task carotid "${args[@]}" --quiet --out "$work/local" >/dev/null
python3 - "$work" <<'PY'
import json, sys
work = sys.argv[1]
def result(d):
    with open(f"{work}/{d}/carotid.json") as f:
        return json.load(f)["result"]
slurm, local = result("slurm"), result("local")
for key in ("plan", "methods", "trials"):
    if slurm[key] != local[key]:
        sys.exit(f"the Slurm sweep's {key} differ from the local run's:\n{slurm[key]}\n{local[key]}")
with open(f"{work}/slurm/carotid.md") as a, open(f"{work}/local/carotid.md") as b:
    if a.read() != b.read():
        sys.exit("the Slurm sweep's table differs from the local run's")
print(f"the Slurm sweep (2 shards, {len(slurm['trials'])} trials) equals the local run")
PY
