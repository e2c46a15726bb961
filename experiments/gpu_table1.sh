#!/usr/bin/env bash
# Table I algorithms at one budget scale, concurrently on one GPU, advanced by one device
# command: every run stops cleanly before MINUTES (--max-minutes) and continues from its
# checkpoint in the next command (--resume; finished runs are skipped). The run directories,
# checkpoints included, go to $OUT/runs_$TAG.tgz; commit them under results/ (ROOT) so the
# next lease continues them. Usage (device machine):
#   SCALE=0.05 SEED=0 MINUTES=8 DEADLINE=$(( $(date +%s) + 560 )) bash experiments/gpu_table1.sh
#   ALGOS="pmtg_ind cmaes_pmtg_ind" TAG=ind SCALE=0.05 bash experiments/gpu_table1.sh  # a subset
#   ALGOS=ppo_pmtg SETS="ppo.policy_init_scale=0.01" ROOT=results/ppo_init0.01_x0.02 ...  # overrides
# Locally afterwards: tar xzf runs_<tag>.tgz -C results && git add results/table1_x<scale>, then
# python -m eetg_jax table --runs-root results/table1_x<scale> --results results/table1_x<scale>
set -u
SCALE=${SCALE:-0.05}
SEED=${SEED:-0}
ME_BATCH=${ME_BATCH:-}  # empty: the preset's (a budget that holds no generation is an error)
# EETG Itr.'s MAP-Elites rounds split its TG budget: at x0.02 a round holds no generation of
# the preset's 4,096 (7,680 episodes need 8 + 2 x batch), so 2,048 there; empty: ME_BATCH
ITR_ME_BATCH=${ITR_ME_BATCH:-$ME_BATCH}
ALGOS=${ALGOS:-eetg pmtg_enc pmtg_ind cmaes_pmtg_enc cmaes_pmtg_ind eetg_itr eetg_itr_policy}
TAG=${TAG:-table1_x${SCALE}_s${SEED}}
MINUTES=${MINUTES:-8}
SETS=${SETS:-}  # config overrides for every run, space-separated KEY=VALUE (each a --set)
# Epoch seconds by which every run must have ended, so that the tarball below is always
# written inside the device command's limit: a run still in a chunk then is killed and
# loses that chunk only (its checkpoints stay). Empty: no deadline (--max-minutes alone
# cannot stop a chunk that outlasts the piece, e.g. a first chunk with its compiles).
DEADLINE=${DEADLINE:-}
# One root for every seed of a scale (run directories are <algo>-paper-x<scale>-s<seed>; runs
# written as <algo>-paper-s<seed> before the name held the scale continue there), so that
# `table --runs-root results/table1_x<scale>` decides the claims over the seeds.
ROOT=${ROOT:-results/table1_x${SCALE}}
mkdir -p "$ROOT" "${OUT:-.}/logs"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # seven processes share the card
pids=()
for a in $ALGOS; do
  extra=()
  for kv in $SETS; do extra+=(--set "$kv"); done
  case $a in
    eetg_itr*) [ -n "$ITR_ME_BATCH" ] && extra+=(--set me.batch_size=$ITR_ME_BATCH) ;;
    eetg*) [ -n "$ME_BATCH" ] && extra+=(--set me.batch_size=$ME_BATCH) ;;
  esac
  limit=()
  # (timeout 0 would mean none: a run started past the deadline gets 1 s)
  [ -n "$DEADLINE" ] && limit=(timeout $(( DEADLINE - $(date +%s) > 0 ? DEADLINE - $(date +%s) : 1 )))
  "${limit[@]}" python3 -m eetg_jax baselines --algos $a --config paper --budget-scale "$SCALE" --seed "$SEED" "${extra[@]}" \
    --runs-root "$ROOT" --resume --max-minutes "$MINUTES" --no-progress > "${OUT:-.}/logs/$a.log" 2>&1 &
  pids+=($!)
  sleep 2
done
fail=0
for p in "${pids[@]}"; do wait "$p" || fail=1; done
grep -h '"wall_seconds"\|stopped after' "${OUT:-.}"/logs/*.log
cp -r "${OUT:-.}/logs" "$ROOT/logs-$(date -u +%Y%m%dT%H%M%S)"
tar czf "${OUT:-.}/runs_$TAG.tgz" -C "$(dirname "$ROOT")" "$(basename "$ROOT")" && rm -rf "${OUT:-.}/logs"
exit $fail
