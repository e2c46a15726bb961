"""Interleaved timing: each round times every (backend, mode, batch) once, so load swings hit
all alike."""

import dataclasses
import os
import statistics
import time

import jax

from eetg_jax import rollout as R
from eetg_jax.bench import random_policy, world_batch
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
cfg = EnvConfig(episode_seconds=1.0)
envs = {b: A1Env(dataclasses.replace(cfg, backend=b)) for b in ("mjx", "c")}
cases = [
    ("mjx", "tg", 16),
    ("mjx", "tg", 64),
    ("mjx", "policy", 16),
    ("mjx", "policy", 64),
    ("c", "tg", 64),
    ("c", "tg", 256),
    ("c", "policy", 64),
    ("c", "policy", 256),
]
fns = {}
for b, mode, n in cases:
    env = envs[b]
    inputs = world_batch(jax.random.key(0), n, "random")
    if mode == "tg":
        f, args = R.make_rollout(env), inputs
    else:
        pf, params = random_policy(env, jax.random.key(1), n, 0.05)
        f, args = R.make_rollout(env, policy_fn=pf, params_axis=0), (*inputs, params)
    f = f.lower(*args).compile()
    jax.block_until_ready(f(*args))
    fns[(b, mode, n)] = (f, args)
times = {c: [] for c in cases}
for r in range(int(os.environ.get("ROUNDS", 4))):
    for c in cases:
        f, args = fns[c]
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times[c].append(time.perf_counter() - t0)
    print("round", r, os.getloadavg(), flush=True)
best = {}
for c in cases:
    sps = c[2] * 240 / min(times[c])
    med = c[2] * 240 / statistics.median(times[c])
    best[c] = sps
    print(
        f"{c[0]:>4} {c[1]:>6} {c[2]:>4}: best {sps:9,.0f} steps/s, median {med:9,.0f}, "
        f"episodes/s {c[2] / min(times[c]):7.1f}"
    )
for mode in ("tg", "policy"):
    m = max(v for k, v in best.items() if k[0] == "mjx" and k[1] == mode)
    cc = max(v for k, v in best.items() if k[0] == "c" and k[1] == mode)
    print(f"{mode}: C best / MJX best = {cc / m:.2f}x")
