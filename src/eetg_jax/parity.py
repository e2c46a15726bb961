"""Episode parity TG by TG (docs/benchmarks.md, "Episode parity TG by TG"): whether two
engines, or two solver settings of one, give the same episodes.

The same open-loop TGs (``parity_tgs``) on the same noisy cells (``parity_worlds``) in
each engine and at several solver settings (``parse_solver``). The engines run in separate
processes (MJX on a GPU, MuJoCo C on a CPU): ``parity_run`` returns one engine's per-world
results, carrying the TG list and a fingerprint of the worlds; ``parity_load`` merges such
results, refusing ones of other TGs or worlds; ``parity_pairs`` says which runs to compare;
``parity_pair`` compares two runs against the pass criteria below and ``format_pair``
writes the comparison as markdown. ``experiments/contact_fidelity.py --parity / --compare``
is the command line.

It stays in the package, beside ``eetg_jax.fidelity``, because ``tests/test_parity.py``
calls these functions directly and would otherwise have to import a script by its path.
"""

from __future__ import annotations

import tempfile
import time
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
from eetg_jax.fidelity import STEP, TROT

# Named TGs: the two trots of the contact-fidelity check and walks with high foot lifts
# (where the engines disagreed before the box-by-box collider: one walk fell in 0.93 of
# stairs worlds in one, 0.47 in the other; docs/choices.md, "Contact").
PARITY_NAMED = (
    STEP,
    TROT,
    "swing=0.04,lift=0.12,gait=walk",
    "swing=0.06,lift=0.15,gait=walk",
    "swing=0.08,lift=0.2,gait=walk",
)
# Pass criteria (docs/benchmarks.md, "Episode parity TG by TG").
TG_GAP_MAX = 0.2  # fall-fraction gap of any TG on any type
TYPE_FALL_MAX = 0.05  # gap of the per-type average fall fraction
TYPE_DIST_MAX = 0.03  # m, gap of the per-type average median distance ...
TYPE_DIST_REL = 0.10  # ... or this fraction of the reference's
FLAG_MAX = 0.05  # share of worlds whose fall flag differs, per type


class Solver(NamedTuple):
    """A solver setting: ``ITERS/LS[:tol=X][:ls_tol=X][:impratio=X][:cone=elliptic][@N]``;
    options not named keep the model's (scene.xml); ``@N`` runs it on N of the TGs only
    (spread over the list), e.g. the 50/50 check of a converged setting."""

    label: str
    iterations: int
    ls_iterations: int
    options: tuple[tuple[str, Any], ...] = ()
    subset: int = 0


_SOLVER_OPTIONS = {"tol": "tolerance", "ls_tol": "ls_tolerance", "impratio": "impratio"}


def parse_solver(spec: str) -> Solver:
    """Parses one setting (see ``Solver``); ValueError naming the bad part."""
    body, _, subset = spec.strip().partition("@")
    head, *opts = body.split(":")
    try:
        iters, ls = (int(v) for v in head.split("/"))
    except ValueError:
        raise ValueError(f"solver {spec!r}: expected ITERS/LS such as 3/6 first") from None
    options = []
    for o in opts:
        k, _, v = o.partition("=")
        if k == "cone" and v in ("pyramidal", "elliptic"):
            options.append(("cone", v))
        elif k in _SOLVER_OPTIONS:
            options.append((_SOLVER_OPTIONS[k], float(v)))
        else:
            raise ValueError(
                f"solver {spec!r}: unknown option {o!r}; allowed: tol=, ls_tol=, impratio=, "
                "cone=pyramidal|elliptic"
            )
    return Solver(spec.strip(), iters, ls, tuple(options), int(subset) if subset else 0)


def solver_model_xml(solver: Solver, workdir: Path) -> str:
    """The model file of a setting: scene.xml itself, or a copy with the options set."""
    if not solver.options:
        return "scene.xml"
    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / "scene.xml"))  # pyright: ignore[reportAttributeAccessIssue]
    for k, v in solver.options:
        if k == "cone":
            v = getattr(mujoco.mjtCone, f"mjCONE_{v.upper()}")  # pyright: ignore[reportAttributeAccessIssue]
        setattr(spec.option, k, v)
    path = workdir / f"scene-{abs(hash(solver.options)):x}.xml"
    path.write_text(spec.to_xml())
    return str(path)


def parity_tgs(
    num_random: int = 48, num_elites: int = 10, seed: int = 0, elites: Path | str | None = None
) -> list[dict[str, Any]]:
    """The TG set: PARITY_NAMED, ``num_random`` random TGs (an equal share per gait, the
    lift stratified over its whole range so high lifts are always in) and ``num_elites``
    elites spread over the cells of ``elites``, a run's ``transfer.npz`` (its
    ``genotypes``: one elite per cell). Deterministic (numpy, ``seed``).

    Raises:
      ValueError: when ``num_elites`` asks for elites and ``elites`` names no file.
    """
    out = [{"name": s, "source": "named", "genotype": tg.parse_tg(s)} for s in PARITY_NAMED]
    rng = np.random.default_rng(seed)
    lo, hi = tg.TG_LOW.astype(np.float64), tg.TG_HIGH.astype(np.float64)
    for g in range(len(tg.GAIT_NAMES)):
        n = num_random // len(tg.GAIT_NAMES) + (g < num_random % len(tg.GAIT_NAMES))
        x = lo + rng.uniform(size=(n, 5)) * (hi - lo)
        x[:, 2] = (rng.permutation(n) + rng.uniform(size=n)) / n * hi[2]  # stratified lift
        x[:, 4] = g + 0.5
        out += [{"name": tg.format_tg(v), "source": "random", "genotype": v} for v in x]
    if num_elites:
        if elites is None:
            raise ValueError(f"num_elites={num_elites}: give elites, a run's transfer.npz")
        elites = Path(elites)
        genotypes = np.load(elites)["genotypes"]
        for c in np.linspace(0, len(genotypes) - 1, num_elites).round().astype(int):
            out.append(
                {
                    "name": f"elite of cell {c}: {tg.format_tg(genotypes[c])}",
                    "source": f"elite {elites.parent.name} cell {c}",
                    "genotype": genotypes[c],
                }
            )
    for i, t in enumerate(out):
        t["index"] = i
        t["genotype"] = [float(v) for v in np.asarray(t["genotype"], np.float32)]
    return out


def parity_worlds(replications: int, seed: int = 0, cells=None):
    """(cells, tasks, terrain keys) of the worlds every TG meets: each cell (default all
    80) x ``replications``, training noise, from ``seed``: the same in any engine."""
    base = np.arange(terrain.NUM_CELLS) if cells is None else np.asarray(cells)
    c = jnp.tile(jnp.asarray(base, jnp.int32), replications)
    tasks, keys = R.cell_batch(c, jax.random.key(seed), noise=True)
    return c, tasks, keys


def world_fingerprint(cells, tasks, keys) -> dict[str, Any]:
    """What makes the worlds identical across engines: cells, noisy parameters, keys."""
    return {
        "cells": np.asarray(cells).tolist(),
        "param": np.round(np.asarray(tasks.param, np.float64), 7).tolist(),
        "env_type": np.asarray(tasks.env_type).tolist(),
        "keys": np.asarray(jax.random.key_data(keys)).tolist(),
    }


def _subset(n: int, k: int) -> np.ndarray:
    return (
        np.arange(n) if not k or k >= n else np.unique(np.linspace(0, n - 1, k).round().astype(int))
    )


def parity_run(
    backend: str,
    solvers: list[Solver],
    tgs: list[dict[str, Any]],
    replications: int = 4,
    seed: int = 0,
    cells=None,
    batch: int = 4096,
    episode_seconds: float = 5.0,
    c_threads: int = 0,
    repeat: int = 1,
    log=print,
    checkpoint=None,
) -> dict[str, Any]:
    """Every TG on every world at each setting on one engine; per-world results.

    The (TG, world) pairs go through one rollout per setting in chunks of at most
    ``batch`` worlds (equal chunks, the last padded, so one compile per setting).
    ``repeat`` > 1 runs the settings round-robin again for timing only. ``checkpoint(out)``,
    if given, is called after each setting (a run cut short keeps what it finished)."""
    worlds = parity_worlds(replications, seed, cells)
    nw = worlds[0].shape[0]
    work = Path(tempfile.mkdtemp(prefix="eetg-parity-"))
    out: dict[str, Any] = {
        "kind": "eetg-parity",
        "backend": backend,
        "seed": seed,
        "replications": replications,
        "episode_seconds": episode_seconds,
        "tgs": tgs,
        "worlds": world_fingerprint(*worlds),
        "runs": [],
        "timing": [],
    }
    log = log or (lambda _: None)
    rollouts: dict[str, Any] = {}
    for rnd in range(repeat):
        for s in solvers:
            idx = _subset(len(tgs), s.subset)
            if s.label not in rollouts:  # one compile per setting, kept for the next round
                cfg = EnvConfig(
                    model_xml=solver_model_xml(s, work),
                    backend=backend,
                    c_threads=c_threads,
                    solver_iterations=s.iterations,
                    ls_iterations=s.ls_iterations,
                    episode_seconds=episode_seconds,
                )
                rollouts[s.label] = R.make_rollout(A1Env(cfg))
            g = np.asarray([tgs[i]["genotype"] for i in idx], np.float32)
            t0 = time.time()
            ep = _episodes(rollouts[s.label], g, worlds, batch)
            wall = time.time() - t0
            timing = _timing(ep, episode_seconds)
            out["timing"].append({"solver": s.label, "round": rnd, **timing})
            log(
                f"{backend} {s.label}: {len(idx)} TGs x {nw} worlds in {wall:.0f} s "
                f"({len(ep['walls'])} chunks of {ep['size']}), "
                f"fell {np.mean(ep['fell'] | ep['nan']):.3f}, "
                f"{timing['physics_steps_per_s']:.0f} physics steps/s"
            )
            if rnd:
                continue
            out["runs"].append(_run_record(backend, s, idx, ep, nw))
            if checkpoint is not None:
                checkpoint(out)
    return out


def _episodes(ro, g: np.ndarray, worlds, batch: int) -> dict[str, Any]:
    """Each TG of ``g`` [n, 5] on each world of ``worlds`` (parity_worlds' triple) through
    ``ro``, in equal chunks of at most ``batch`` pairs, the last padded with the first
    pair. Per pair, TG-major: fell, nan, distance, ret; per chunk: its wall time and the
    control steps its worlds were alive; and the chunk size."""
    cw, tw, kw = worlds
    nw = cw.shape[0]
    pair_tg, pair_w = np.repeat(np.arange(g.shape[0]), nw), np.tile(np.arange(nw), g.shape[0])
    total = pair_tg.shape[0]
    chunks = -(-total // batch)
    size = -(-total // chunks)
    res, walls = [], []
    for k in range(chunks):
        sel = np.arange(k * size, (k + 1) * size)
        sel = np.where(sel < total, sel, 0)  # padding: repeats the first pair
        t0 = time.time()
        w = pair_w[sel]
        r = ro(jnp.asarray(g[pair_tg[sel]]), jax.tree.map(lambda a, w=w: a[w], tw), kw[w], cw[w])
        r = jax.tree.map(np.asarray, (r.fell, r.nan, r.distance_x, r.ret, r.steps))
        walls.append(time.time() - t0)
        res.append([a[: min(size, total - k * size)] for a in r])
    fell, nan, dist, ret, _ = (np.concatenate(a) for a in zip(*res, strict=True))
    return {
        "fell": fell,
        "nan": nan,
        "distance": dist,
        "ret": ret,
        "total": total,
        "size": size,
        "walls": walls,
        "alive": [int(a[4].sum()) for a in res],
    }


def _timing(ep: dict[str, Any], episode_seconds: float) -> dict[str, Any]:
    """Physics steps simulated per second, the first chunk (compile, C's model pool) left
    out where there are more; C skips fallen worlds, MJX steps them all."""
    walls, alive, size = ep["walls"], ep["alive"], ep["size"]
    later = slice(1, None) if len(walls) > 1 else slice(None)
    seconds = max(sum(walls[later]), 1e-9)
    return {
        "worlds": ep["total"],
        "chunk": size,
        "chunk_seconds": walls,
        "chunk_control_steps_alive": alive,
        "physics_steps_per_s": EnvConfig.substeps * sum(alive[later]) / seconds,
        # every world's every step, the count MJX steps (and the GPU budget's)
        "physics_steps_per_s_all": EnvConfig.substeps
        * round(episode_seconds / EnvConfig.ctrl_dt)
        * size
        * len(walls[later])
        / seconds,
    }


def _run_record(backend: str, s: Solver, idx, ep: dict[str, Any], nw: int) -> dict[str, Any]:
    """One setting's results as parity_run keeps them: per TG, each world's fall flag
    (1 fell, n NaN, 0 upright), distance and return."""
    flags = np.where(ep["nan"], "n", np.where(ep["fell"], "1", "0"))
    return {
        "backend": backend,
        "solver": s.label,
        "iterations": s.iterations,
        "ls_iterations": s.ls_iterations,
        "options": dict(s.options),
        "per_tg": [
            {
                "tg": int(i),
                "fell": "".join(flags[j * nw : (j + 1) * nw]),
                "distance": np.round(ep["distance"][j * nw : (j + 1) * nw], 4).tolist(),
                "ret": np.round(ep["ret"][j * nw : (j + 1) * nw], 2).tolist(),
            }
            for j, i in enumerate(idx)
        ],
    }


def parity_load(results: list[dict[str, Any]]) -> tuple[dict[str, Any], dict]:
    """Merges parity_run results (of either engine) that share the TG list and worlds;
    ValueError naming what differs. Returns (the shared part, {(backend, solver): run})."""
    first, runs = results[0], {}
    for r in results:
        for k in ("seed", "replications", "episode_seconds"):
            if r[k] != first[k]:
                raise ValueError(f"parity results differ in {k}: {r[k]!r} against {first[k]!r}")
        if [t["genotype"] for t in r["tgs"]] != [t["genotype"] for t in first["tgs"]]:
            raise ValueError("parity results differ in their TG genotypes")
        a, b = r["worlds"], first["worlds"]
        for k in ("cells", "env_type", "keys"):
            if a[k] != b[k]:
                raise ValueError(f"parity results differ in their worlds ({k})")
        if not np.allclose(a["param"], b["param"], rtol=0, atol=1e-5):
            raise ValueError("parity results differ in their worlds (noisy cell parameters)")
        for run in r["runs"]:
            runs[(run["backend"], run["solver"])] = run
    return first, runs


def tg_stats(per_tg: dict[str, Any], types: np.ndarray, present) -> dict[str, np.ndarray]:
    """One TG of a run: its fall flag per world, and per type of ``present`` (env type
    indices) its fall fraction and median x distance (``types``: each world's type)."""
    fell = np.frombuffer(per_tg["fell"].encode(), np.uint8) != ord("0")
    dist = np.asarray(per_tg["distance"], np.float64)
    return {
        "fell": fell,
        "fall": np.array([fell[types == t].mean() for t in present]),
        "median": np.array([np.median(dist[types == t]) for t in present]),
    }


def parity_pair(shared: dict[str, Any], a: dict, b: dict) -> dict[str, Any]:
    """Run ``a`` against run ``b`` (the reference) on the TGs both have: per TG and type
    the fall fractions and median x distances, per type their averages over the TGs, the
    share of worlds whose fall flag differs, and the three pass criteria."""
    types = np.asarray(shared["worlds"]["env_type"])
    pa, pb = {p["tg"]: p for p in a["per_tg"]}, {p["tg"]: p for p in b["per_tg"]}
    common = sorted(set(pa) & set(pb))
    present = [t for t in range(terrain.NUM_TYPES) if (types == t).any()]
    sa = [tg_stats(pa[i], types, present) for i in common]
    sb = [tg_stats(pb[i], types, present) for i in common]
    fall_a, fall_b = np.stack([s["fall"] for s in sa]), np.stack([s["fall"] for s in sb])
    med_a, med_b = np.stack([s["median"] for s in sa]), np.stack([s["median"] for s in sb])
    differ = np.stack([x["fell"] != y["fell"] for x, y in zip(sa, sb, strict=True)])
    gap = fall_a - fall_b
    worst = np.argmax(np.abs(gap), axis=0)
    per_type = []
    for t, type_index in enumerate(present):
        da, db = med_a[:, t].mean(), med_b[:, t].mean()
        per_type.append(
            {
                "type": terrain.ENV_TYPES[type_index],
                "fall_a": fall_a[:, t].mean(),
                "fall_b": fall_b[:, t].mean(),
                "median_a": da,
                "median_b": db,
                "max_tg_gap": gap[worst[t], t],
                "max_tg": common[worst[t]],
                "flag_differs": differ[:, types == type_index].mean(),
                "dist_ok": abs(da - db) <= max(TYPE_DIST_MAX, TYPE_DIST_REL * abs(db)),
            }
        )
    checks = {
        f"no TG's fall-fraction gap above {TG_GAP_MAX} on any type": bool(
            np.all(np.abs(gap) <= TG_GAP_MAX)
        ),
        f"per-type average fall fractions within {TYPE_FALL_MAX}": all(
            abs(p["fall_a"] - p["fall_b"]) <= TYPE_FALL_MAX for p in per_type
        ),
        f"per-type average median distances within {TYPE_DIST_MAX} m or {TYPE_DIST_REL:.0%}": all(
            p["dist_ok"] for p in per_type
        ),
        f"fall flag differs in at most {FLAG_MAX:.0%} of worlds on every type": all(
            p["flag_differs"] <= FLAG_MAX for p in per_type
        ),
    }
    return {
        "a": f"{a['backend']} {a['solver']}",
        "b": f"{b['backend']} {b['solver']}",
        "tgs": common,
        "worlds": int(types.shape[0]),
        "fall_a": fall_a,
        "fall_b": fall_b,
        "median_a": med_a,
        "median_b": med_b,
        "flag_differs_per_tg": differ.mean(axis=1),
        "per_type": per_type,
        "checks": checks,
        "passed": all(checks.values()),
    }


def parity_pairs(runs: dict, reference: str = "30/30") -> list[tuple[tuple, tuple]]:
    """Which runs to compare: C against MJX at every setting both have, and each engine's
    settings against its ``reference`` (the reference against a subset run too, e.g. its
    50/50 convergence check)."""
    out = []
    for e, s in runs:  # MJX against C at its setting (a subset against C's full run too)
        if e == "mjx":
            full = s.partition("@")[0]
            c = next((("c", x) for x in (s, full) if ("c", x) in runs), None)
            if c is not None:
                out.append((("mjx", s), c))
    for e, s in runs:
        # A subset run (``3/6@16``) against the reference of the same subset where there is
        # one (``30/30@16``), else against the full reference.
        sub = s.partition("@")[2]
        refs = ([f"{reference}@{sub}"] if sub else []) + [reference]
        ref = next((r for r in refs if (e, r) in runs), None)
        if ref is not None and s != ref:
            out.append(((e, s), (e, ref)))
    return out


def format_pair(p: dict[str, Any], shared: dict[str, Any], per_tg: bool = False) -> str:
    """Markdown: the per-type table and the PASS / FAIL lines (and the per-TG table)."""
    names = [t["name"] for t in shared["tgs"]]
    n_tg, nw = len(p["tgs"]), p["worlds"]
    lines = [
        f"### {p['a']} against {p['b']} ({n_tg} TGs x {nw} worlds)",
        "",
        f"| type | fell, {p['a']} | fell, {p['b']} | largest TG gap | "
        f"median x, {p['a']} / {p['b']} (m) | fall flag differs |",
        "|---|---|---|---|---|---|",
    ]
    for t in p["per_type"]:
        lines.append(
            f"| {t['type']} | {t['fall_a']:.3f} | {t['fall_b']:.3f} | "
            f"{t['max_tg_gap']:+.2f} (TG {t['max_tg']}) | "
            f"{t['median_a']:+.3f} / {t['median_b']:+.3f} | {t['flag_differs']:.1%} |"
        )
    lines.append("")
    lines += [f"- {'PASS' if ok else 'FAIL'}: {c}" for c, ok in p["checks"].items()]
    if per_tg:
        types = " | ".join(t["type"] for t in p["per_type"])
        lines += [
            "",
            f"Fall fraction per TG and type, {p['a']} / {p['b']} (gaps above {TG_GAP_MAX} "
            "in bold), and the share of its worlds whose fall flag differs:",
            "",
            f"| TG | {types} | flag differs |",
            "|---" * (len(p["per_type"]) + 2) + "|",
        ]
        for j, i in enumerate(p["tgs"]):
            cells = []
            for t in range(len(p["per_type"])):
                a, b = p["fall_a"][j, t], p["fall_b"][j, t]
                c = f"{a:.2f} / {b:.2f}"
                cells.append(f"**{c}**" if abs(a - b) > TG_GAP_MAX else c)
            lines.append(
                f"| {i}: `{names[i]}` | {' | '.join(cells)} | {p['flag_differs_per_tg'][j]:.1%} |"
            )
    return "\n".join(lines)
