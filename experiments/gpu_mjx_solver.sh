#!/usr/bin/env bash
# One device command: MJX's own training solver on the GPU, and the pipeline against bench.
#  1. Episode parity TG by TG (the 63 TGs x 320 worlds of results/contact_parity/) at each of
#     SOLVERS: which settings stay within the bounds of MJX's converged self (30/30).
#  2. bench at the GPU training solver (MJX_SOLVER, default 6/12): open loop and policy over
#     batch sizes, so a chunk of the pipeline can be held against bench at its own batch.
#  3. The same policy rollouts with XLA's command buffers over while loops (a launch-overhead
#     lever at batches below the card's saturation).
#  0. The host CPU against this project's (isa_divergence.py --reference): does its XLA CPU
#     code under the package's AVX2 cap give the committed episode bit for bit?
#     c_host: MuJoCo C at 10 / 20 on the parity TGs on the host's CPU, the same question
#     over 20,160 episodes.
#  4. The paper preset's pipeline, one MAP-Elites chunk and two ARS chunks of 16,384
#     rollouts (DIRECTIONS=8192; ARS_CHUNK iterations a chunk, default 4): history.csv's wall
#     seconds per chunk against 2. SKIP=parity,bench_cmdbuf (gpu_step.sh) for a short lease.
# Writes $OUT/*.json, logs and pipe.tgz (the run directory); compare here with
#   python experiments/contact_fidelity.py --compare results/contact_parity/c_30x30.json mjx.json
# On a fresh machine each new shape compiles for about 50 s (an H200, 2026-12-24: bench's
# TG rollouts at 4,096 worlds took 50 s, at 16,384 53 s, compiles and 3 timed episodes), so
# the steps do not fit one 10-minute call; two calls:
#   SKIP=c_host,pipe,bench_cmdbuf END=$(( $(date +%s) + 560 )) bash experiments/gpu_mjx_solver.sh
#   SKIP=isa,c_host,parity,bench END=$(( $(date +%s) + 560 )) bash experiments/gpu_mjx_solver.sh
# and the host CPU alone (isa, then c_host):
#   SKIP=parity,bench,pipe,bench_cmdbuf END=$(( $(date +%s) + 560 )) bash experiments/gpu_mjx_solver.sh
set -u
O=${OUT:-.}
END=${END:-0}
TAIL=${TAIL:-10}
SOLVERS=${SOLVERS:-30/30,6/12,4/8,3/6}
MJX_SOLVER=${MJX_SOLVER:-6/12}
it=${MJX_SOLVER%/*}; ls=${MJX_SOLVER#*/}
source "$(dirname "$0")/gpu_step.sh"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$O/card.txt"
step isa 90 env JAX_PLATFORMS=cpu python3 experiments/isa_divergence.py --isas package,native \
  --reference results/isa_divergence/walk_slope10_1s.json --json "$O/isa.json" --md "$O/isa.md"
# The host CPU's MuJoCo C at 10 / 20 on the 63 parity TGs (the spread of fall flags against
# results/contact_parity/c_10x20.json, this project's AMD EPYC): compare here with
#   python experiments/contact_fidelity.py --compare results/contact_parity/c_10x20.json c_host.json
step c_host 360 env JAX_PLATFORMS=cpu python3 experiments/contact_fidelity.py --parity --backends c \
  --solver 10/20 --tgs-from results/contact_parity/c_30x30.json --json "$O/c_host.json"
step parity 300 python3 experiments/contact_fidelity.py --parity --backends mjx --solver "$SOLVERS" \
  --tgs-from results/contact_parity/c_30x30.json --json "$O/mjx.json"
B=(python3 -m eetg_jax bench --backends mjx --no-c --seconds 1 --repeats 3
   --set solver_iterations="$it" --set ls_iterations="$ls")
step bench 250 "${B[@]}" --rollouts tg,policy --batch-sizes 4096,16384 \
  --policy-batch-sizes 8192,16384 --json "$O/bench.json"
N=${DIRECTIONS:-8192}
step pipe 430 python3 -m eetg_jax eetg --config paper --seed 0 --run-dir "$O/pipe" --no-progress \
  --set env.backend=mjx --set env.solver_iterations="$it" --set env.ls_iterations="$ls" \
  --set ars.num_directions="$N" --set ars.top_directions=$(( N / 2 )) \
  --set tg_episodes=16392 --set policy_episodes=$(( 16 * N )) --set ars_chunk="${ARS_CHUNK:-4}" --set eval_replications=2
[ -d "$O/pipe" ] && tar czf "$O/pipe.tgz" -C "$O" pipe && rm -rf "$O/pipe"
CB=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
step bench_cmdbuf 120 env XLA_FLAGS="$CB" "${B[@]}" --rollouts policy --batch-sizes 8192 \
  --policy-batch-sizes 8192 --json "$O/bench_cmdbuf.json"
