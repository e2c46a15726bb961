#!/usr/bin/env bash
# All seven Table I algorithms at one budget scale, concurrently on one GPU, then a tarball
# of the run directories (checkpoints left out) under $OUT. Usage (device machine):
#   SCALE=0.01 ME_BATCH=512 bash experiments/gpu_table1.sh
# Locally afterwards: tar xzf runs_table1.tgz -C runs_gpu && python -m eetg_jax table --runs-root runs_gpu/runs
set -u
SCALE=${SCALE:-0.01}
ME_BATCH=${ME_BATCH:-512}  # Table I x SCALE TG episodes must hold whole MAP-Elites batches
ROOT=${OUT:-.}/runs
mkdir -p "$ROOT" "${OUT:-.}/logs"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # seven processes share the card
pids=()
for a in eetg pmtg_enc pmtg_ind cmaes_pmtg_enc cmaes_pmtg_ind eetg_itr eetg_itr_policy; do
  extra=()
  case $a in eetg*) extra=(--set me.batch_size=$ME_BATCH) ;; esac
  python3 -m eetg_jax baselines --algos $a --config paper --budget-scale "$SCALE" "${extra[@]}" \
    --runs-root "$ROOT" --no-progress > "${OUT:-.}/logs/$a.log" 2>&1 &
  pids+=($!)
  sleep 2
done
fail=0
for p in "${pids[@]}"; do wait "$p" || fail=1; done
grep -h '"wall_seconds"' "${OUT:-.}"/logs/*.log
cd "${OUT:-.}" && tar czf runs_table1.tgz --exclude=checkpoints runs logs && rm -rf runs logs
exit $fail
