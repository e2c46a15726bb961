"""PPO-PMTG's speed on a CPU (docs/choices.md, "PPO-PMTG"): the small preset's chunk at
`make baselines`' budget (32 worlds, 512-256-128 networks, 15 training steps = 38,400
environment steps), compiled then run twice, and brax's own ppo.train on a tiny grid env
(4 worlds, 2 epochs of 8 training steps). Prints one JSON object; run with
EETG_COMPILE_CACHE=0 for cold compiles.

    python experiments/ppo_pmtg_cpu_timing.py [--what chunk|ppo_train|both]
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from eetg_jax import driver
from eetg_jax.algorithms import ppo_pmtg
from eetg_jax.config import EnvConfig
from eetg_jax.utils import enable_compile_cache, machine


def chunk_timing() -> dict:
    cfg = driver.resolve_config("ppo_pmtg", "small", budget_scale=driver.SMALL_BUDGET_SCALE)
    t0 = time.time()
    pieces = ppo_pmtg.build(cfg)
    ts = ppo_pmtg.init_training_state(pieces, jax.random.PRNGKey(0))
    t1 = time.time()
    ts, m = pieces.chunk(jax.random.key(0), ts)
    jax.block_until_ready(ts)
    t2 = time.time()
    ts, m = pieces.chunk(jax.random.key(1), ts)
    jax.block_until_ready(ts)
    t3 = time.time()
    steps = float(m["ppo/env_steps"])
    return {
        "build_s": round(t1 - t0, 1),
        "first_chunk_s": round(t2 - t1, 1),
        "second_chunk_s": round(t3 - t2, 1),
        "env_steps_per_chunk": steps,
        "env_steps_per_s": round(steps / (t3 - t2), 1),
        "episodes_ended_second_chunk": float(m["ppo/episodes_ended"]),
        "mean_episode_return_second_chunk": round(float(m["ppo/mean_episode_return"]), 2),
    }


def ppo_train_timing() -> dict:
    from brax.training.agents.ppo import train as ppo_train

    p = ppo_pmtg.SMOKE_PPO
    cfg = ppo_pmtg.PPOPMTGConfig(
        env=EnvConfig(episode_seconds=0.5, env_encoding=True, backend="mjx"), ppo=p
    )
    grid = ppo_pmtg.build(cfg).grid
    jax.device_put_replicated = ppo_pmtg.device_put_replicated  # pyright: ignore[reportAttributeAccessIssue]
    t0 = time.time()
    epochs = []
    ppo_train.train(
        grid,
        num_timesteps=16 * p.env_steps_per_training_step,
        episode_length=grid.episode_steps,
        **p.train_kwargs(),
        seed=3,
        num_evals=3,  # two training epochs
        run_evals=False,
        progress_fn=lambda step, m: epochs.append(
            {"env_steps": step, "wall_s": round(time.time() - t0, 1)}
        ),
    )
    return {"wall_s": round(time.time() - t0, 1), "epochs": epochs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", choices=("chunk", "ppo_train", "both"), default="both")
    args = ap.parse_args()
    enable_compile_cache()
    out: dict = {"machine": machine(), "backend": jax.default_backend()}
    if args.what in ("chunk", "both"):
        out["small_chunk"] = chunk_timing()
    if args.what in ("ppo_train", "both"):
        out["ppo_train"] = ppo_train_timing()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
