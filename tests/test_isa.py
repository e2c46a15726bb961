"""One episode, bit for bit, under two instruction-set settings: importing eetg_jax caps XLA's
CPU code at AVX2 (``_setup.cap_cpu_isa``), so a CPU with AVX-512 compiles the controller,
observation and reward as an AVX2 one does.

The episode is one second of the walk of TG 5 on slope:10 in MuJoCo C at 10 / 20; every
control step's qpos, qvel, foot targets, TG phases and observation, the terrain and the
return are hashed into one digest (experiments/isa_divergence.py). Each setting is compiled
as users compile it, in a subprocess without the suite's -O0 (conftest.py).

- The package's own cap (nothing set) and ``XLA_FLAGS=--xla_cpu_max_isa=AVX2`` give the same
  bits, and AVX (no AVX2 / FMA) does not: the cap is in force end to end, and the digest
  sees an instruction-set change (without FMA the spawn pose already differs by an ulp).
- On the CPU model the committed reference was made on
  (``results/isa_divergence/walk_slope10_1s.json``: this project's 2-core AMD EPYC), the
  digest is the committed one. Whether another CPU model gives it too is measured by
  ``isa_divergence.py --isas AVX2 --reference results/isa_divergence/walk_slope10_1s.json``
  on that CPU (docs/choices.md, "The same numbers on any x86-64 CPU"), not asserted here.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "results" / "isa_divergence" / "walk_slope10_1s.json"
SUITE_ONLY_FLAGS = ("--xla_backend_optimization_level", "--xla_llvm_disable_expensive_passes")


def _episode(tmp_path: Path, isas: str) -> dict:
    ref = json.loads(REFERENCE.read_text())
    w = ref["world"]
    flags = [
        f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(SUITE_ONLY_FLAGS)
    ]
    env = {k: v for k, v in os.environ.items() if k != "EETG_XLA_MAX_ISA"}
    out = tmp_path / f"{isas.replace(',', '_')}.json"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "isa_divergence.py"),
            "--isas",
            isas,
            "--tg",
            w["tg"],
            "--env",
            w["env"],
            "--seconds",
            str(w["seconds"]),
            "--seed",
            str(w["seed"]),
            "--backend",
            w["backend"],
            "--json",
            str(out),
        ],
        env={**env, "XLA_FLAGS": " ".join(flags)},
        check=True,
        capture_output=True,
    )
    got = json.loads(out.read_text())
    assert got["world"]["solver"] == w["solver"] == [10, 20]
    return got


def test_one_episode_is_bitwise_equal_under_the_packages_cap_and_an_explicit_avx2(tmp_path):
    got = _episode(tmp_path, "package,AVX2,AVX")
    assert got["settings"]["AVX2"]["digest"] == got["reference_digest"]
    assert got["settings"]["AVX"]["digest"] != got["reference_digest"]

    ref = json.loads(REFERENCE.read_text())
    if got["machine"]["cpu"] == ref["machine"]["cpu"]:
        assert got["reference_digest"] == ref["reference_digest"], (
            f"under the AVX2 cap this {got['machine']['cpu']} computes another episode than the "
            f"committed one: return {got['reference_return']!r} against "
            f"{ref['reference_return']!r}"
        )
