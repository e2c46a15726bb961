"""Contact fidelity: the project's terrain against exact reference geometry, and MJX
against MuJoCo C on the same worlds (docs/choices.md, "Contact"; docs/benchmarks.md,
"Contact fidelity").

Open-loop TG episodes, many starts each (random initial base velocities), in pairs of
worlds that are physically the same surface: the project's terrain (heightfield columns
+ ramp, as training sees it) and an exact reference built from MuJoCo primitives (a plane
for flat ground, boxes at the exact stair risers and beam edges), with tilted gravity as
a second form of an incline. Both engines (MJX, MuJoCo C), at the training solver and
converged.

- ``run_world``: one world's episodes on one engine; ``check``: every pair of ``PAIRS``
  on each engine and solver, a row each (``format_row``, ``TABLE_HEAD``); ``engine_gaps``:
  the rows' MJX-vs-C gaps.
- ``cells_gap``: MJX against C in median return per terrain type on the 80 noisy cells.

``experiments/contact_fidelity.py`` prints the table and ``tests/test_contact.py`` keeps the
main cases as assertions, so the check lives here, where both import it. Episode parity TG
by TG, the other engine study, is ``eetg_jax.parity``.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco  # compiled, no type stubs: hence the pyright ignores below
import numpy as np

from eetg_jax import rollout as R
from eetg_jax import tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import MODELS_DIR, A1Env

TROT = "swing=0.08,lift=0.05,gait=trot"  # a fast trot, flips half the time: sensitive to contact
STEP = "swing=0.04,lift=0.04,gait=trot"  # a slower stepping trot
STAND = "swing=0,lift=0,gait=trot"  # standing still
SOLVERS = {
    "training": (0, 0),  # each engine's own (config.ENGINE_SOLVER)
    "converged": (50, 50),
}


class World(NamedTuple):
    """One surface in one form. ``env`` is the terrain spec the robot spawns on and that
    termination reads (``TYPE=VALUE``); ``reference`` None is the project's own terrain,
    else the exact geometry that replaces it: "plane" (z = 0), "stairs" (one box per
    tread, risers at the exact positions) or "beam" (the beam as one box over a floor)."""

    name: str
    env: str
    reference: str | None = None
    gravity_deg: float = 0.0  # gravity tilted towards -x by this angle (a downhill incline)


def _geom_like(spec, like, geom_type):
    """A new world geom with ``like``'s contact settings (the floor's)."""
    g = spec.worldbody.add_geom()
    g.type = geom_type
    for a in ("contype", "conaffinity", "condim", "solref", "solimp", "friction"):
        setattr(g, a, getattr(like, a))
    return g


def _box(spec, lo, hi, like) -> None:
    g = _geom_like(spec, like, mujoco.mjtGeom.mjGEOM_BOX)  # pyright: ignore[reportAttributeAccessIssue]
    g.size = [(h - lo_) / 2 for lo_, h in zip(lo, hi, strict=True)]
    g.pos = [(h + lo_) / 2 for lo_, h in zip(lo, hi, strict=True)]


def world_xml(world: World, base_xml: str = "scene.xml") -> str:
    """The MJCF of a world: the project's scene, with gravity tilted and, for a reference,
    the heightfield and ramp out of contact and the exact geometry in their place."""
    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / base_xml))  # pyright: ignore[reportAttributeAccessIssue]
    if world.gravity_deg:
        a = np.deg2rad(world.gravity_deg)
        spec.option.gravity = [-9.81 * np.sin(a), 0.0, -9.81 * np.cos(a)]
    if world.reference is None:
        return spec.to_xml()
    floor, ramp = spec.geom("floor"), spec.geom("ramp")
    t, p, _ = terrain.parse_env(world.env)
    bottom = terrain.Z_BASE
    if world.reference == "plane":
        if (t, p) not in ((1, 0.0), (2, 0.0)):
            raise ValueError(f"a plane stands for flat ground (stairs=0), not {world.env!r}")
        g = _geom_like(spec, floor, mujoco.mjtGeom.mjGEOM_PLANE)  # pyright: ignore[reportAttributeAccessIssue]
        g.size = [10.0, 10.0, 0.1]
    elif world.reference == "stairs" and t == 1:
        _box(
            spec,
            (terrain.X_MIN, terrain.Y_MIN, bottom),
            (terrain.START_PAD, terrain.Y_MAX, 0.0),
            floor,
        )
        x, n = terrain.START_PAD, 1
        while x < terrain.X_MAX:
            x1 = min(x + terrain.STAIR_TREAD, terrain.X_MAX)
            _box(spec, (x, terrain.Y_MIN, bottom), (x1, terrain.Y_MAX, n * p), floor)
            x, n = x1, n + 1
    elif world.reference == "beam" and t == 3:
        _box(spec, (terrain.X_MIN, -p / 2, bottom), (terrain.X_MAX, p / 2, 0.0), floor)
        _box(
            spec,
            (terrain.X_MIN, terrain.Y_MIN, bottom),
            (terrain.X_MAX, terrain.Y_MAX, -terrain.BEAM_DROP),
            floor,
        )
    else:
        raise ValueError(f"no reference {world.reference!r} for {world.env!r}")
    floor.conaffinity = 0
    ramp.conaffinity = 0
    return spec.to_xml()


@dataclasses.dataclass
class Episodes:
    """Per-start results of one (world, TG, engine, solver)."""

    upright: np.ndarray  # bool: not ended by a fall (tilt, low trunk) or NaN
    distance: np.ndarray  # trunk x displacement (m)
    ret: np.ndarray


def run_world(
    world: World,
    tg_specs: tuple[str, ...],
    backend: str,
    solver: str,
    starts: int,
    seconds: float,
    noise: float = 0.05,
    seed: int = 0,
    workdir: Path | None = None,
) -> dict[str, Episodes]:
    """``starts`` open-loop episodes of each TG in ``world`` on one engine, all in one
    batched rollout (one compile per world and engine)."""
    iters, ls = SOLVERS[solver]
    workdir = workdir or Path(tempfile.mkdtemp(prefix="eetg-fidelity-"))
    tag = f"{world.env}-{world.reference}-{world.gravity_deg}".replace("=", "_")
    xml = workdir / f"{tag}.xml"
    if not xml.exists():
        xml.write_text(world_xml(world))
    cfg = EnvConfig(
        model_xml=str(xml),
        backend=backend,
        solver_iterations=iters,
        ls_iterations=ls,
        episode_seconds=seconds,
        spawn_velocity_noise=noise,
    )
    env = A1Env(cfg)
    n = starts * len(tg_specs)
    task, cell = terrain.spec_task(world.env)
    tasks = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,)), task)
    keys = jax.random.split(jax.random.key(seed), starts)
    keys = jnp.concatenate([keys] * len(tg_specs))  # the same starts for every TG
    x = jnp.repeat(jnp.stack([jnp.asarray(tg.parse_tg(t)) for t in tg_specs]), starts, axis=0)
    res = R.make_rollout(env)(x, tasks, keys, jnp.full((n,), cell, jnp.int32))
    res = jax.tree.map(np.asarray, res)
    out = {}
    for i, t in enumerate(tg_specs):
        sl = slice(i * starts, (i + 1) * starts)
        out[t] = Episodes(~(res.fell[sl] | res.nan[sl]), res.distance_x[sl], res.ret[sl])
    return out


def summary(e: Episodes) -> dict[str, float]:
    return {
        "upright": float(np.mean(e.upright)),
        "median_distance": float(np.median(e.distance)),
        "median_return": float(np.median(e.ret)),
    }


# The pairs of the check: (project world, its exact reference); reference None: project-only
# rows (a slope's pad + ramp is exact by construction; MJX against C is what they show).
PAIRS: tuple[tuple[World, World | None], ...] = (
    (World("flat", "stairs=0"), World("flat", "stairs=0", "plane")),
    (
        World("flat, gravity 5 deg", "stairs=0", None, 5.0),
        World("flat, gravity 5 deg", "stairs=0", "plane", 5.0),
    ),
    (
        World("flat, gravity -11.5 deg", "stairs=0", None, -11.5),
        World("flat, gravity -11.5 deg", "stairs=0", "plane", -11.5),
    ),
    (World("stairs up 0.1", "stairs=0.1"), World("stairs up 0.1", "stairs=0.1", "stairs")),
    (World("stairs down 0.1", "stairs=-0.1"), World("stairs down 0.1", "stairs=-0.1", "stairs")),
    (World("beam 0.4", "beam=0.4"), World("beam 0.4", "beam=0.4", "beam")),
    (World("slope 5", "slope=5"), None),
    (World("slope -11.5", "slope=-11.5"), None),
)


def check(
    tgs=(TROT, STEP),
    backends=("mjx", "c"),
    solvers=("training", "converged"),
    starts: int = 12,
    seconds: float = 5.0,
    pairs=PAIRS,
    log=print,
) -> list[dict[str, Any]]:
    """Every pair x engine x solver x TG; one row each with both forms' summaries."""
    rows, work = [], Path(tempfile.mkdtemp(prefix="eetg-fidelity-"))
    for project, reference in pairs:
        for solver in solvers:
            for backend in backends:
                proj = run_world(
                    project, tuple(tgs), backend, solver, starts, seconds, workdir=work
                )
                ref = (
                    run_world(reference, tuple(tgs), backend, solver, starts, seconds, workdir=work)
                    if reference is not None
                    else None
                )
                for t in tgs:
                    row = {
                        "world": project.name,
                        "tg": t,
                        "engine": backend,
                        "solver": solver,
                        "project": summary(proj[t]),
                    }
                    if ref is not None:
                        row["reference"] = summary(ref[t])
                    rows.append(row)
                    log(format_row(row))
    return rows


def format_row(row: dict[str, Any]) -> str:
    p, r = row["project"], row.get("reference")
    ref = f"{r['upright']:.2f} / {r['median_distance']:+.3f}" if r else "(exact by construction)"
    return (
        f"| {row['world']} | `{row['tg']}` | {row['engine']} | {row['solver']} | "
        f"{p['upright']:.2f} / {p['median_distance']:+.3f} | {ref} |"
    )


TABLE_HEAD = (
    "| world | TG | engine | solver | project: upright / median x (m) | exact reference |\n"
    "|---|---|---|---|---|---|"
)


def engine_gaps(rows: list[dict[str, Any]]) -> list[str]:
    """MJX-vs-C gap of the project's median distance, per (world, TG, solver)."""
    out = []
    by = {(r["world"], r["tg"], r["solver"], r["engine"]): r for r in rows}
    for (w, t, s, e), r in by.items():
        if e != "mjx" or (w, t, s, "c") not in by:
            continue
        a, b = r["project"]["median_distance"], by[(w, t, s, "c")]["project"]["median_distance"]
        out.append(f"| {w} | `{t}` | {s} | {a:+.3f} | {b:+.3f} | {a - b:+.3f} |")
    return out


def cells_gap(
    tgs=(TROT, STEP),
    backends=("mjx", "c"),
    replications: int = 2,
    seed: int = 0,
    solver: str = "training",
    seconds: float = 5.0,
) -> dict[str, Any]:
    """Median return per terrain type over the 80 noisy cells x ``replications`` (the
    training noise, fresh terrain per replication) of each open-loop TG, per engine, and
    the MJX-vs-C gap in % of C's median (the goal the training solver was chosen by: within
    10 % on every type; docs/choices.md, "Contact")."""
    iters, ls = SOLVERS[solver]
    cells = jnp.tile(jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32), replications)
    tasks, keys = R.cell_batch(cells, jax.random.key(seed), noise=True)
    out: dict[str, Any] = {"replications": replications, "solver": solver, "medians": {}}
    for backend in backends:
        env = A1Env(
            EnvConfig(
                backend=backend, solver_iterations=iters, ls_iterations=ls, episode_seconds=seconds
            )
        )
        ro = R.make_rollout(env)
        for t in tgs:
            x = jnp.broadcast_to(jnp.asarray(tg.parse_tg(t)), (cells.shape[0], 5))
            ret = np.asarray(ro(x, tasks, keys, cells).ret)
            types = np.asarray(cells) // terrain.NUM_VARIANTS
            out["medians"][f"{backend} {t}"] = {
                name: float(np.nanmedian(ret[types == i]))
                for i, name in enumerate(terrain.ENV_TYPES)
            }
    if set(backends) >= {"mjx", "c"}:
        out["gap_percent"] = {
            t: {
                k: 100.0
                * (out["medians"][f"mjx {t}"][k] - out["medians"][f"c {t}"][k])
                / abs(out["medians"][f"c {t}"][k])
                for k in terrain.ENV_TYPES
            }
            for t in tgs
        }
    return out
