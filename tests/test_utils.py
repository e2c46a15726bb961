"""utils.machine(): every result file names the machine it was made on."""

import json

from eetg_jax import utils


def test_machine_names_the_cpu_cores_and_accelerator():
    m = utils.machine()
    assert isinstance(m["cpu"], str) and m["cpu"].strip()
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert isinstance(m["platform"], str) and m["platform"]
    assert isinstance(m["accelerator"], str) and m["accelerator"]
    assert isinstance(m["devices"], int) and m["devices"] >= 1
    # the versions that can move a CPU's numbers (XLA, the physics, libm)
    assert {"jax", "jaxlib", "mujoco", "libc"} <= set(m["software"])
    assert m["software"]["jax"] == __import__("jax").__version__
    assert json.loads(json.dumps(m)) == m  # goes into JSON files as it is


def test_machine_name_reads_old_strings_and_new_dicts():
    # files written before machine() hold a string (platform.platform() or a label)
    assert utils.machine_name("Linux-6.18-x86_64") == "Linux-6.18-x86_64"
    m = {"cpu": "AMD EPYC", "cores": 2, "accelerator": "cpu", "devices": 1}
    assert utils.machine_name(m) == "AMD EPYC, 2 cores"
    gpu = {**m, "cores": 16, "accelerator": "NVIDIA H100", "devices": 2}
    assert utils.machine_name(gpu) == "2 x NVIDIA H100 (AMD EPYC, 16 cores)"
    assert utils.machine_name({**gpu, "name": "the lab's box"}) == "the lab's box"
    assert utils.machine_name(None) == "?"


def _flags_after_import(env_extra: dict) -> tuple[str, str]:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("EETG_XLA_MAX_ISA",)}
    env["XLA_FLAGS"] = " ".join(
        f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_cpu_max_isa=")
    )
    env.update(env_extra)
    code = (
        "import os, eetg_jax\nfrom eetg_jax import utils\n"
        "print(os.environ.get('XLA_FLAGS', ''))\nprint(utils._xla_cpu_max_isa())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout.splitlines()
    return out[-2], out[-1]


def test_importing_the_package_caps_xla_cpu_code_at_avx2_unless_told_otherwise():
    # the cap: with and without FMA / AVX2 one episode's return differs by 3 after 5 s
    # (results/isa_divergence/), so every CPU compiles as an AVX2 one does
    flags, isa = _flags_after_import({})
    assert "--xla_cpu_max_isa=AVX2" in flags.split() and isa == "AVX2"
    flags, isa = _flags_after_import({"EETG_XLA_MAX_ISA": "native"})
    assert "--xla_cpu_max_isa" not in flags and isa == "native"
    # the user's own flag wins, and is not doubled
    flags, isa = _flags_after_import({"XLA_FLAGS": "--xla_cpu_max_isa=SSE4_2"})
    assert flags.split() == ["--xla_cpu_max_isa=SSE4_2"] and isa == "SSE4_2"
