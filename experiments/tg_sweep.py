"""Open-loop TG sweep: gait x swing x lift on near-flat cells, for several PD / foot-height
settings. Prints a markdown table (used for docs/open_loop_tgs.md).

    python experiments/tg_sweep.py [--seconds 5] [--cell slope:10]
"""

import argparse
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import rollout as R
from eetg_jax import tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env

SETTINGS = {
    "kp100 kd(1,2,2) h-0.25": dict(kp=(100.0, 100.0, 100.0), kd=(1.0, 2.0, 2.0), foot_height=-0.25),
    "kp(100,200,200) kd1 h-0.25": dict(
        kp=(100.0, 200.0, 200.0), kd=(1.0, 1.0, 1.0), foot_height=-0.25
    ),
    "kp100 kd(1,2,2) h-0.22": dict(kp=(100.0, 100.0, 100.0), kd=(1.0, 2.0, 2.0), foot_height=-0.22),
    "kp(100,200,200) kd(1,2,2) h-0.27": dict(
        kp=(100.0, 200.0, 200.0), kd=(1.0, 2.0, 2.0), foot_height=-0.27
    ),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--cell", default="slope:10")
    ap.add_argument("--settings", default="|".join(SETTINGS), help="|-separated setting names")
    a = ap.parse_args()
    _, _, cell = terrain.parse_env(a.cell)
    grid = list(itertools.product(range(4), (0.04, 0.08), (0.05, 0.08, 0.12)))
    x = jnp.array([[s, 0.0, lift, 0.0, g] for g, s, lift in grid], jnp.float32)
    cells = jnp.full((len(grid),), cell, jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(0), False)
    names = a.settings.split("|")
    cols = {}
    for name in names:
        env = A1Env(EnvConfig(episode_seconds=a.seconds, **SETTINGS[name]))
        r = R.make_rollout(env)(x, tasks, keys, cells)
        cols[name] = (np.asarray(r.distance_x), np.asarray(r.fell), np.asarray(r.ret))
    print(f"Cell {a.cell}, {a.seconds:g} s, open loop; distance x (m) / return, F = fell\n")
    print("| gait | swing | lift | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    for i, (g, s, lift) in enumerate(grid):
        vals = [
            f"{cols[n][0][i]:.2f}{' F' if cols[n][1][i] else ''} / {cols[n][2][i]:.1f}"
            for n in names
        ]
        print(f"| {tg.GAIT_NAMES[g]} | {s} | {lift} | " + " | ".join(vals) + " |")


if __name__ == "__main__":
    main()
