#!/usr/bin/env bash
# One shard of an `fmsched study` per task of a Slurm job array.
#
#   runs=$(fmsched study SPEC.yaml --out OUT --list | wc -l)   # how many runs
#   jid=$(sbatch --parsable --array=0-7 scripts/slurm/study.sbatch SPEC.yaml OUT)
#   sbatch --dependency=afterok:$jid --wrap "fmsched study merge OUT/shard-* --out OUT/merged"
#
# Task I of N runs `fmsched study SPEC --out OUT/shard-I --shard auto`: the
# shard comes from SLURM_ARRAY_TASK_ID (minus SLURM_ARRAY_TASK_MIN) and
# SLURM_ARRAY_TASK_COUNT, so the array must be consecutive (--array=0-7 or
# 1-8, with or without a %K limit; no step). A task that is requeued or
# resubmitted skips the runs it finished and resumes a training stopped
# halfway. Each run trains on up to 2 cores (the learners' two threads) and
# evaluates on SLURM_CPUS_PER_TASK threads. docs/study.md has the expected
# cost of the shipped specs. FMSCHED names the binary (default: fmsched on
# PATH); SPEC and OUT are relative to the submission directory.
#SBATCH --job-name=fmsched-study
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --output=fmsched-study-%A_%a.out
set -euo pipefail
if [ $# -ne 2 ]; then
  echo "usage: sbatch --array=0-(N-1) $0 SPEC.yaml OUT_DIR" >&2
  exit 2
fi
spec=$1
out=$2
: "${SLURM_ARRAY_TASK_ID:?not a job array task: submit with sbatch --array=0-(N-1)}"
bin=${FMSCHED:-fmsched}
mkdir -p "$out"
exec nice -n "${FMSCHED_NICE:-0}" "$bin" study "$spec" --out "$out/shard-$SLURM_ARRAY_TASK_ID" \
  --shard auto --threads "${SLURM_CPUS_PER_TASK:-1}"
