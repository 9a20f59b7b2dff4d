#!/usr/bin/env bash
# Slurm job array: one binsynth shard per array task, for clusters without Ray.
#
#   sbatch --array=0-99 scripts/slurm_array.sbatch render_configs/ycb.yaml /mnt/cluster/ds 100
#   # when all tasks are done:
#   .venv/bin/python -m generator merge /mnt/cluster/ds_merged /mnt/cluster/ds/shard_*
#
# A task that dies (node failure, preemption, time limit) is safe to resubmit as is: the same
# command resumes its shard directory, keeping finished scenes and redoing the partial one.
#SBATCH --job-name=binsynth
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --requeue
# A config with render.device gpu (docs/config.md) needs one GPU per task: remove one '#' below.
# (auto takes a GPU where the node has one, else the CPU; gpu on a node without one exits 2 at once.)
##SBATCH --gres=gpu:1
set -euo pipefail
config=${1:?config file}
out_root=${2:?shared output root}
num_shards=${3:?number of shards (the array size)}
index=${SLURM_ARRAY_TASK_ID:?run this as a job array}
cd "${SLURM_SUBMIT_DIR:-$(dirname "$0")/..}"
exec .venv/bin/python -m generator generate --config "$config" \
    --out "$out_root/shard_$(printf '%04d' "$index")" --shard "$index/$num_shards" --quiet
