#!/usr/bin/env bash
# Table I algorithms at one budget scale, concurrently on one GPU, then a tarball of the run
# directories (checkpoints left out) under $OUT. Usage (device machine):
#   SCALE=0.01 ME_BATCH=512 bash experiments/gpu_table1.sh
#   ALGOS="pmtg_ind cmaes_pmtg_ind" TAG=ind SCALE=0.01 bash experiments/gpu_table1.sh  # a subset,
#     when all seven would not fit one 10-minute device command
# Locally afterwards: tar xzf runs_table1.tgz -C runs_gpu && python -m eetg_jax table --runs-root runs_gpu/runs
set -u
SCALE=${SCALE:-0.01}
ME_BATCH=${ME_BATCH:-512}  # Table I x SCALE TG episodes must hold whole MAP-Elites batches
ALGOS=${ALGOS:-eetg pmtg_enc pmtg_ind cmaes_pmtg_enc cmaes_pmtg_ind eetg_itr eetg_itr_policy}
TAG=${TAG:-table1}
LIMIT=${LIMIT:-560}  # seconds per run, so the tarball is still written inside a 10-minute command
ROOT=${OUT:-.}/runs
mkdir -p "$ROOT" "${OUT:-.}/logs"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # seven processes share the card
pids=()
for a in $ALGOS; do
  extra=()
  case $a in eetg*) extra=(--set me.batch_size=$ME_BATCH) ;; esac
  timeout "$LIMIT" python3 -m eetg_jax baselines --algos $a --config paper --budget-scale "$SCALE" "${extra[@]}" \
    --runs-root "$ROOT" --no-progress > "${OUT:-.}/logs/$a.log" 2>&1 &
  pids+=($!)
  sleep 2
done
fail=0
for p in "${pids[@]}"; do wait "$p" || fail=1; done
grep -h '"wall_seconds"' "${OUT:-.}"/logs/*.log
cd "${OUT:-.}" && tar czf "runs_$TAG.tgz" --exclude=checkpoints runs logs && rm -rf runs logs
exit $fail
