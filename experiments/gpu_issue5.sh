#!/usr/bin/env bash
# Issue-5 measurements in one device command, each step bounded so the JSONs written so far
# come back: policy rollouts at the ARS widths, a large fall-through sample at 1 and 2 solver
# iterations (random TGs included), the max_contact_points and Triton-GEMM levers, the valid no-contact
# profile, the largest batch.
#   bash experiments/gpu_issue5.sh        # writes $OUT/*.json and $OUT/*.log
#   END=$(( $(date +%s) + 200 )) bash experiments/gpu_issue5.sh   # steps that fit before END
#   TAR=$OUT/issue5.tgz ...   # also re-tar $OUT after every step
set -u
END=${END:-0}
O=${OUT:-.}
P="python3 -m eetg_jax bench"
FT="--fall-through --fall-random --fall-batch 65536"
source "$(dirname "$0")/gpu_step.sh"
step widths 120 $P --batch-sizes 16384 --policy-batch-sizes 8192,16384 --seconds 1 --repeats 3 --json "$O/bench_widths.json"
step fall_through 110 $P --rollouts none --no-c $FT --solver-iterations 1,2 --seconds 1 --repeats 1 --json "$O/fall_65536.json"
step max_batch 110 $P --rollouts none --no-c --batch-sizes 32768 --seconds 0.1 --find-max-batch --json "$O/max_batch.json"
step iter1 100 $P --batch-sizes 16384 --policy-batch-sizes 8192 --no-c --set solver_iterations=1 --seconds 1 --repeats 3 --json "$O/bench_iter1.json"
step contacts8 100 $P --rollouts tg --batch-sizes 16384 --no-c $FT --solver-iterations 2 --set max_contact_points=8 --seconds 1 --repeats 2 --json "$O/contacts8.json"
XLA_FLAGS=--xla_gpu_triton_gemm_any=true step triton_gemm 70 $P --rollouts tg --batch-sizes 16384 --no-c --seconds 1 --repeats 2 --json "$O/triton_gemm.json"
step profile 90 python3 experiments/profile_pieces.py --batch 16384 --seconds 1 --pieces physics,nocontact --json "$O/profile_nocontact.json"
