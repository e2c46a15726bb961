"""Where two x86-64 CPUs part: one episode, step by step, under capped CPU instruction sets.

    python experiments/isa_divergence.py --isas native,AVX2,AVX,SSE4_2 \\
        --tg swing=0.0510,turn=0.0405,lift=0.0700,y=-0.0472,gait=walk --env slope:10 \\
        --json results/isa_divergence/walk_slope.json --md results/isa_divergence/walk_slope.md

XLA compiles its CPU code for the CPU it runs on (vector width, fused multiply-add, its
vectorised sin/cos/exp); MuJoCo C is one prebuilt library. ``XLA_FLAGS=--xla_cpu_max_isa=X``
makes this machine compile as a CPU without the instructions above X would, so one machine
shows what another would compute. Each setting runs in its own process (the flag is read
once): one world (``--env``, ``--tg``, ``--seed``; the terrain of ``env.spawn``), the episode
in the chosen engine with an observation hook on every control step: qpos, qvel (the
physics' state), the foot targets of the step (the TG and the inverse kinematics, computed
by XLA), the TG phases and the policy observation. The parent compares each setting with
the first, bit for bit: the first control step where each quantity differs, and how far
apart they end. If the foot targets part at a step whose incoming state is still identical,
the difference starts in XLA's controller code; if the state parts first, in the physics
step (MuJoCo C, or the PD law around it). The terrain itself (hfield) is compared too.

Across CPUs: every setting's digest (sha256 of all of the above and the return) goes into the
JSON; on another machine ::

    python experiments/isa_divergence.py --isas package,native \
        --reference results/isa_divergence/walk_slope10_1s.json

runs the committed reference's world under the package's cap and says whether its bits are
the committed ones (exit 1 if not). Where the reference's step-by-step trace sits beside it
(the same name, ``.npz``; written with ``--trace-out``), this machine's first setting is also
compared with it quantity by quantity, as two settings on one machine are: which of qpos,
qvel, foot targets, phases and observation parts first, at which step, so the part of the
code that differs between the two machines is named (``against_reference_trace``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

QUANTITIES = ("qpos", "qvel", "feet", "phase", "obs")


def child(a) -> None:
    """One setting: the episode's per-step quantities to a .npz."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import utils
    from eetg_jax.cli.common import Parser, add_world_args, env_config_from_args, single_world
    from eetg_jax.envs.a1.env import A1Env
    from eetg_jax.episode import concrete
    from eetg_jax.rollout import make_rollout

    p = Parser(prog="isa_divergence child")
    add_world_args(p)
    args = p.parse_args(
        ["--env", a.env, "--tg", a.tg, "--seconds", str(a.seconds), "--seed", str(a.seed)]
        + (["--noise"] if a.noise else [])
        + [f"--set=backend={a.backend}"]
        + [f"--set={s}" for s in a.set]
    )
    x, tasks, keys, cells = single_world(args)
    env = A1Env(concrete(env_config_from_args(args)))  # the engine's own solver, recorded
    ro = make_rollout(
        env,
        observe=lambda s: {
            "qpos": s.data.qpos,
            "qvel": s.data.qvel,
            "feet": s.feet_prev[0],
            "phase": s.phase,
            "obs": s.obs,
        },
    )
    res = ro(x, tasks, keys, cells)
    obs = {k: np.asarray(v[:, 0]) for k, v in res.observed.items()}
    hfield = np.asarray(
        jax.jit(env.spawn)(jnp.asarray(x[0]), jax.tree.map(lambda t: t[0], tasks), keys[0])[0]
    )
    np.savez(
        a.child_out,
        hfield=hfield,
        ret=np.asarray(res.ret[0]),
        fell=np.asarray(res.fell[0]),
        steps=np.asarray(res.steps[0]),
        machine=json.dumps(utils.machine()),
        backend=env.config.backend,
        solver=np.array([env.config.solver_iterations, env.config.ls_iterations]),
        **obs,
    )


def first_difference(a: np.ndarray, b: np.ndarray) -> dict:
    """First time index (axis 0) where a and b differ bitwise, and the gaps."""
    diff = np.abs(a.astype(np.float64) - b.astype(np.float64)).reshape(len(a), -1).max(axis=1)
    bits = (a != b).reshape(len(a), -1).any(axis=1)
    first = int(np.argmax(bits)) if bits.any() else None
    out = {"first_step": first, "max_gap_end": float(diff[-1]), "max_gap": float(diff.max())}
    if first is not None:
        out["gap_at_first"] = float(diff[first])
    return out


def digest(run: dict) -> str:
    """sha256 of every per-step quantity, the terrain and the return: equal digests, equal bits
    (tests/test_isa.py holds a committed one against this machine's)."""
    h = hashlib.sha256()
    for k in QUANTITIES + ("hfield", "ret", "fell"):
        h.update(np.ascontiguousarray(run[k]).tobytes())
    return h.hexdigest()


def compare(ref: dict, other: dict) -> dict:
    out = {q: first_difference(ref[q], other[q]) for q in QUANTITIES}
    out["hfield_equal"] = bool(np.array_equal(ref["hfield"], other["hfield"]))
    out["digest"] = digest(other)
    out["return"] = float(other["ret"])
    out["fell"] = bool(other["fell"])
    # The step where the incoming state was still the same but the controller's targets
    # were not: XLA's code; the state first: the physics.
    fq = [out[q]["first_step"] for q in ("qpos", "qvel")]
    fs = min((f for f in fq if f is not None), default=None)
    ff = out["feet"]["first_step"]
    # qpos entries apart at reset (0-2 base position, 3-6 quaternion, 7-18 joints): the
    # spawn pose is XLA's (terrain height under the feet, the inverse kinematics)
    out["reset_qpos_entries_apart"] = np.flatnonzero(ref["qpos"][0] != other["qpos"][0]).tolist()
    if fs is None and ff is None:
        out["source"] = "identical"
    elif fs == 0:
        out["source"] = "reset (XLA): the spawn state already differs"
    elif ff is not None and (fs is None or ff <= fs):
        out["source"] = "controller (XLA): foot targets part first"
    else:
        out["source"] = "physics step: the state parts before the foot targets"
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--isas",
        default="native,AVX2,AVX,SSE4_2",
        help="XLA CPU instruction-set caps, the first the reference; 'native' (or "
        "'default') = none, the CPU's own; 'package' = the cap importing "
        "eetg_jax sets (AVX2)",
    )
    p.add_argument(
        "--reference",
        help="a JSON this script wrote (on another CPU): run its "
        "world and exit 1 unless this run's reference digest equals its one",
    )
    p.add_argument("--tg", default="swing=0.0510,turn=0.0405,lift=0.0700,y=-0.0472,gait=walk")
    p.add_argument("--env", default="slope:10")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", action="store_true")
    p.add_argument("--backend", default="c", choices=("c", "mjx"))
    p.add_argument("--set", action="append", default=[], help="EnvConfig override")
    p.add_argument("--json")
    p.add_argument("--md")
    p.add_argument(
        "--trace-out",
        help="write the first setting's step-by-step trace (.npz) here, for --reference on "
        "another machine (beside the reference JSON, same name)",
    )
    p.add_argument("--child-out", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child_out:
        child(a)
        return 0
    if a.reference:  # the reference's own world
        w = json.loads(Path(a.reference).read_text())["world"]
        a.tg, a.env, a.seconds, a.seed, a.noise, a.backend = (
            w["tg"],
            w["env"],
            w["seconds"],
            w["seed"],
            w["noise"],
            w["backend"],
        )
    isas = [s for s in a.isas.split(",") if s]
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for isa in isas:
            env = dict(os.environ)
            flags = [
                f
                for f in env.get("XLA_FLAGS", "").split()
                if not f.startswith("--xla_cpu_max_isa=")
            ]
            env.pop("EETG_XLA_MAX_ISA", None)
            if isa in ("native", "default"):
                # importing eetg_jax would cap the child at AVX2 (_setup.cap_cpu_isa)
                env["EETG_XLA_MAX_ISA"] = "native"
            elif isa != "package":  # "package": whatever importing eetg_jax sets
                flags.append(f"--xla_cpu_max_isa={isa}")
            env["XLA_FLAGS"] = " ".join(flags)
            out = Path(tmp) / f"{isa}.npz"
            cmd = [
                sys.executable,
                __file__,
                "--child-out",
                str(out),
                "--tg",
                a.tg,
                "--env",
                a.env,
                "--seconds",
                str(a.seconds),
                "--seed",
                str(a.seed),
                "--backend",
                a.backend,
            ] + (["--noise"] if a.noise else [])
            cmd += [f"--set={s}" for s in a.set]
            subprocess.run(cmd, env=env, check=True)
            with np.load(out) as z:
                runs[isa] = {k: z[k] for k in z.files}
            if a.trace_out and isa == isas[0]:
                Path(a.trace_out).parent.mkdir(parents=True, exist_ok=True)
                Path(a.trace_out).write_bytes(out.read_bytes())
    ref = runs[isas[0]]
    result = {
        "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "machine": json.loads(str(ref["machine"])),
        "world": {
            "tg": a.tg,
            "env": a.env,
            "seconds": a.seconds,
            "seed": a.seed,
            "noise": a.noise,
            "backend": str(ref["backend"]),
            "solver": ref["solver"].tolist(),
            "control_steps": int(len(ref["qpos"]) - 1),
        },
        "reference": isas[0],
        "reference_return": float(ref["ret"]),
        "reference_fell": bool(ref["fell"]),
        "reference_digest": digest(ref),
        "settings": {isa: compare(ref, runs[isa]) for isa in isas[1:]},
    }
    trace = Path(a.reference).with_suffix(".npz") if a.reference else None
    if trace is not None and trace.exists():
        with np.load(trace) as z:
            there = {k: z[k] for k in z.files}
        result["against_reference_trace"] = {
            "trace": str(trace),
            "machine_there": json.loads(str(there["machine"])),
            **compare(there, ref),
        }
    text = json.dumps(result, indent=1)
    print(text)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    if a.md:
        Path(a.md).parent.mkdir(parents=True, exist_ok=True)
        Path(a.md).write_text(markdown(result))
    if a.reference:
        other = json.loads(Path(a.reference).read_text())
        same = other["reference_digest"] == result["reference_digest"]
        print(
            f"{'same bits as' if same else 'NOT the bits of'} {a.reference} "
            f"({other['machine'].get('cpu', other['machine'])} under "
            f"{other['reference']}): return {result['reference_return']!r} here, "
            f"{other['reference_return']!r} there"
        )
        t = result.get("against_reference_trace")
        if t is not None and not same:
            parts = ", ".join(
                f"{q} at step {t[q]['first_step']} ({t[q]['gap_at_first']:.1e})"
                for q in QUANTITIES
                if t[q]["first_step"] is not None
            )
            print(f"first parting from the trace: {t['source']}; {parts or 'no quantity'}")
        return 0 if same else 1
    return 0


def markdown(r: dict) -> str:
    w = r["world"]
    lines = [
        f"One episode ({w['backend']} at {w['solver'][0]} / {w['solver'][1]}, {w['env']}, "
        f"`{w['tg']}`, {w['seconds']} s = {w['control_steps']} control steps, seed "
        f"{w['seed']}) against XLA's `{r['reference']}` instruction set on {r['machine']['cpu']}; "
        f"reference return {r['reference_return']:.4f}, fell {r['reference_fell']}.",
        "",
        "| cap | hfield | "
        + " | ".join(f"{q}: first step (gap there, gap at end)" for q in QUANTITIES)
        + " | return | fell | source |",
        "|---|---|" + "---|" * len(QUANTITIES) + "---:|---|---|",
    ]
    for isa, c in r["settings"].items():
        cells = []
        for q in QUANTITIES:
            d = c[q]
            cells.append(
                "identical"
                if d["first_step"] is None
                else f"{d['first_step']} ({d['gap_at_first']:.1e}, {d['max_gap_end']:.1e})"
            )
        lines.append(
            f"| {isa} | {'equal' if c['hfield_equal'] else 'differs'} | "
            + " | ".join(cells)
            + f" | {c['return']:.4f} | {c['fell']} | {c['source']} |"
        )
    return "\n".join(lines) + "\n\nCommand: `python experiments/" + r["command"] + "`\n"


if __name__ == "__main__":
    sys.exit(main())
