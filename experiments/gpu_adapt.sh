#!/usr/bin/env bash
# Adaptation (docs/adaptation.md) on one GPU: train an EETG run (paper preset x BUDGET_SCALE,
# as results/gpu_eetg) and run `adapt` on it, then tar the run (checkpoints included) to $OUT.
# The device image lacks mujoco/brax/evosax/tinygp: carry .whl (filled as
# ../shared/tools/gpu-wheels says, plus tinygp==0.3.1 equinox==0.13.8 jaxtyping==0.3.11
# wadler_lindig==0.1.8).
#   BUDGET_SCALE=0.02 bash experiments/gpu_adapt.sh
set -u
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD/src:${PYTHONPATH:-}
RUN=${RUN:-results/eetg-gpu-adapt}
O=${OUT:-.}
name=$(basename "$RUN")
python3 -m eetg_jax eetg --config paper --budget-scale "${BUDGET_SCALE:-0.02}" --run-dir "$RUN" --no-progress \
  --set eval_replications=5 --max-minutes "${MINUTES:-5}" 2>&1 | grep -v -i "import warp"
python3 -m eetg_jax adapt "$RUN" --replications "${REPS:-5}" --envs-per-cell "${ENVS:-2}" 2>&1 | grep -v -i "import warp"
rc=${PIPESTATUS[0]}
tar czf "$O/$name.tgz" -C "$(dirname "$RUN")" "$name"
exit "$rc"
