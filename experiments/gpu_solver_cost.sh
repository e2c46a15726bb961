#!/usr/bin/env bash
# One device command: the corrected contact's MJX throughput at the training solver (10 / 20
# since issue 29; open loop at 16,384 worlds, policy at 8,192 and 16,384), the open-loop cost
# of 3 / 6 (the solver before) and 30 / 30 (issue 29's converged reference), and MuJoCo C on
# the machine's own cores at the training solver. Writes $OUT/*.json and logs.
#   END=$(( $(date +%s) + 540 )) bash experiments/gpu_solver_cost.sh
set -u
O=${OUT:-.}
END=${END:-0}
B="python3 -m eetg_jax bench --seconds 1 --repeats 3"
TAIL=14
source "$(dirname "$0")/gpu_step.sh"
step bench 240 $B --backends mjx --no-c --batch-sizes 16384 --policy-batch-sizes 8192,16384 --json "$O/bench.json"
step solver_3_6 110 $B --backends mjx --no-c --rollouts tg --batch-sizes 16384 --set solver_iterations=3 --set ls_iterations=6 --json "$O/bench_3_6.json"
step solver_30_30 120 $B --backends mjx --no-c --rollouts tg --batch-sizes 16384 --set solver_iterations=30 --set ls_iterations=30 --json "$O/bench_30_30.json"
step c_cores 100 $B --backends c --no-c --c-batch-sizes 256,2048 --json "$O/bench_c.json"
