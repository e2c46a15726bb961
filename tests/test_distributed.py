"""Runs over several local CPU processes (jax.distributed over localhost, gloo collectives)
end where one process ends; process 0 alone touches the run directory; a dead peer stops
the others with an error.

Each multi-process test starts N copies of a script with subprocess, as JAX's own
tests/multiprocess tests do: ``jax.distributed.initialize('localhost:PORT', N, i)``.
"""

import json
import os
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from eetg_jax import multihost

# A guard against a hang, not a time limit (the shared 2-core machine ran the C test's
# processes ~3x slower under load than alone).
SUBPROCESS_TIMEOUT = 1200


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(devices_per_process: int = 1) -> dict:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    if devices_per_process > 1:
        flag = f"--xla_force_host_platform_device_count={devices_per_process}"
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}"
    return env


def _launch(script: str, n: int, args: list[str], devices_per_process: int = 1, timeout=None):
    """Starts ``script`` as processes 0..n-1 of one job (n = 1: one plain process) and
    waits for all; returns [(returncode, stdout, stderr, seconds until it ended)] by
    process id."""
    port = str(_free_port())
    procs, t0 = [], time.time()
    for i in range(n):
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", script, str(n), str(i), port, *args],
                env=_env(devices_per_process),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )

    def wait(p):
        stdout, stderr = p.communicate(timeout=timeout or SUBPROCESS_TIMEOUT)
        return p.returncode, stdout, stderr, time.time() - t0  # when this one ended

    with ThreadPoolExecutor(n) as pool:
        futures = [pool.submit(wait, p) for p in procs]
        try:
            return [f.result() for f in futures]
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise


def _result(outcome) -> dict:
    rc, stdout, stderr, _ = outcome
    assert rc == 0, stderr[-4000:]
    line = next(ln for ln in stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


# ---------------------------------------------------------------- training runs
# Process i's run directories live under ROOT/p<i>: process 0 must write its own, and the
# others must neither write theirs nor need to read one (they get everything from
# process 0), which a directory only process 0 has shows.
TRAIN = r"""
import json, sys
n, i, port, root, backend = int(sys.argv[1]), int(sys.argv[2]), *sys.argv[3:6]
plan = json.loads(sys.argv[6])  # algorithm -> {"resume", "evaluate", "fixed_eval": bool}
from eetg_jax import multihost
if n > 1:
    multihost.initialize(multihost.DistributedConfig(f"localhost:{port}", n, i))
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
import jax
import numpy as np
from eetg_jax import driver
from eetg_jax.algorithms.registry import ALGORITHMS

# 15-step episodes. EETG: 8 random cells, 1 MAP-Elites step of 8 offspring, 1 ARS
# iteration of 4 rollouts. PMTG (Enc.): 2 ARS iterations of 4 rollouts. PMTG (Ind.): 1 ARS
# iteration of 80 cells x 2 rollouts. The evaluation and the fixed set: 80 cells x 1.
# "resume": stopped after the first chunk, then resumed.
TINY = {
    "eetg": ("tg_episodes=16", "policy_episodes=8", "me.batch_size=8", "me.init_fraction=0.1",
             "me_chunk=1", "ars.num_directions=2", "ars.top_directions=1", "ars_chunk=1"),
    "pmtg_enc": ("policy_episodes=8", "ars.num_directions=2", "ars.top_directions=1",
                 "ars_chunk=1"),
    "pmtg_ind": ("policy_episodes=160", "ars.num_directions=1", "ars.top_directions=1",
                 "ars_chunk=1"),
}
out = {"processes": jax.process_count(), "devices": jax.device_count()}
for name, how in plan.items():
    sets = ("env.episode_seconds=0.25", f"env.backend={backend}", "eval_replications=1",
            "eval_batch=80", f"fixed_eval_replications={int(how.get('fixed_eval', False))}",
            f"num_devices={jax.device_count()}")
    cfg = driver.resolve_config(name, "small", overrides=sets + TINY[name])
    pieces = ALGORITHMS[name].build(cfg)
    run = f"{root}/p{i}/{name}"
    stopped = None
    if how["resume"]:
        stopped = driver.run_algorithm(name, cfg, run, progress=False, stop_after=1,
                                       evaluate=False, pieces=pieces)["stopped_after"]
    s = driver.run_algorithm(name, cfg, run, resume=how["resume"], progress=False,
                             evaluate=False, pieces=pieces)
    leaves = jax.tree_util.tree_leaves_with_path(multihost.to_host(s["state"]))
    out[name] = {
        "state": {jax.tree_util.keystr(p): np.nan_to_num(np.asarray(v, float), neginf=-1e9).tolist()
                  for p, v in leaves},
        "stopped_after": stopped,
        "backend": cfg.env.backend,
        "final": {k: v for k, v in s["final"].items() if k.startswith("fixed_eval/")},
    }
    if how["evaluate"]:  # the run's own config (its devices), from its checkpoint
        ev = driver.evaluate_run(run)
        out[name]["evaluation"] = ev["median_return"]
        out[name]["evaluation_tg_only"] = ev.get("median_return_tg_only")
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def c_runs(tmp_path_factory):
    """EETG (stopped and resumed, with the fixed set) and PMTG (Ind., evaluated) in MuJoCo
    C: one process, then two of one device each. (C programs hold a host callback, which
    JAX's persistent cache does not keep: each process compiles them, ~40 s here.)"""
    root = tmp_path_factory.mktemp("c_runs")
    plan = {
        "eetg": {"resume": True, "evaluate": False, "fixed_eval": True},
        "pmtg_ind": {"resume": False, "evaluate": True},
    }
    args = lambda name: [str(root / name), "c", json.dumps(plan)]  # noqa: E731
    one = _result(_launch(TRAIN, 1, args("one"))[0])
    two = [_result(o) for o in _launch(TRAIN, 2, args("two"))]
    return root, one, two


def _close(a, b, rtol, atol, what):
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=atol, err_msg=what)


def _close_in_most_cells(a, b, what, tol=1e-3, allowed=4):
    """Rows (cells) equal to tol (relative, and absolute 1e-4) but for at most ``allowed``
    (test_sharding's rule for per-cell results: contact amplifies rounding in a few)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.all(np.abs(a - b) <= 1e-4 + tol * np.abs(b), axis=tuple(range(1, a.ndim)))
    assert ok.sum() >= len(ok) - allowed, f"{what}: cells {np.where(~ok)[0].tolist()} differ"


@pytest.mark.multiprocess
@pytest.mark.slow
def test_two_c_processes_end_where_one_process_ends(c_runs):
    _, one, two = c_runs
    assert [r["processes"] for r in (one, *two)] == [1, 2, 2]
    assert two[0] == two[1]  # every process ends with the whole, same state
    eetg_1, eetg_2 = one["eetg"], two[0]["eetg"]
    assert eetg_2["backend"] == "c" and eetg_2["stopped_after"] == 1
    # MAP-Elites' open-loop episodes are C physics world by world, the same wherever a
    # world runs: the same grid, to the bit.
    for k in (".me.repertoire.genotypes", ".me.repertoire.fitnesses", ".me.generation"):
        assert eetg_2["state"][k] == eetg_1["state"][k], k
    # The policy's MLP runs in each process's shard of the batch (another XLA program), a
    # few float32 ulps that contact amplifies: test_sharding's tolerances.
    _close(
        eetg_1["state"][".ars.policy_params"],
        eetg_2["state"][".ars.policy_params"],
        1e-3,
        1e-4,
        "policy",
    )
    _close(
        eetg_1["state"][".ars.normalizer.mean"],
        eetg_2["state"][".ars.normalizer.mean"],
        1e-3,
        1e-3,
        "observation mean",
    )
    # The fixed evaluation set after each chunk (the training curves): 80 worlds split
    # over the processes inside the training loop, the state read on every process.
    fixed_1, fixed_2 = eetg_1["final"], eetg_2["final"]
    assert fixed_1.keys() == fixed_2.keys() and "fixed_eval/tg_mean_return" in fixed_1
    for k, m in fixed_1.items():
        assert abs(fixed_2[k] - m) <= 1e-3 * abs(m) + 1e-3, (k, m, fixed_2[k])
    # PMTG (Ind.): 80 per-cell ARS vmapped over the (cells, pop) mesh, C per process.
    ind_1, ind_2 = one["pmtg_ind"], two[0]["pmtg_ind"]
    assert ind_2["state"][".tg"] == ind_1["state"][".tg"]
    for k in (".ars.policy_params", ".ars.normalizer.mean"):
        _close_in_most_cells(ind_2["state"][k], ind_1["state"][k], k)
    # Its evaluation: 80 worlds split over the processes (each simulates its own in C).
    for t, m in ind_1["evaluation"].items():
        assert abs(ind_2["evaluation"][t] - m) <= 1e-3 * abs(m) + 1e-3, (t, m, ind_2["evaluation"])


@pytest.mark.multiprocess
@pytest.mark.slow
def test_only_process_0_touches_the_run_directory(c_runs):
    root, _, _ = c_runs
    lead = root / "two" / "p0"
    for name in ("eetg", "pmtg_ind"):
        files = {p.name for p in (lead / name).iterdir()}
        assert {"config.json", "history.csv", "summary.json", "checkpoints"} <= files, files
    assert (lead / "pmtg_ind" / "evaluation.npz").is_file()
    # Process 1 was given its own path, never created: it resumed (EETG) and evaluated
    # (PMTG) from process 0's checkpoints without a directory of its own.
    assert not (root / "two" / "p1").exists()
    summary = json.loads((lead / "eetg" / "summary.json").read_text())
    assert summary["processes"] == 2


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_two_processes_of_two_devices_end_where_one_device_ends(tmp_path):
    """PMTG (Enc.) in MJX, SPMD over the 4 devices of 2 processes, stopped, resumed and
    evaluated, against one process of one device. (MJX's programs are in the persistent
    compile cache after the first run, but each process traces them, ~10 s a program
    here: one algorithm, the cheapest; EETG's MJX chunks are test_sharding's, on 2 devices
    of one process, and EETG runs over processes in the C test above.)"""
    plan = json.dumps({"pmtg_enc": {"resume": True, "evaluate": True}})
    one = _result(_launch(TRAIN, 1, [str(tmp_path / "one"), "mjx", plan])[0])
    outs = _launch(TRAIN, 2, [str(tmp_path / "two"), "mjx", plan], devices_per_process=2)
    two = [_result(o) for o in outs]
    assert [(r["processes"], r["devices"]) for r in two] == [(2, 4), (2, 4)]
    assert two[0] == two[1]
    a, b = one["pmtg_enc"], two[0]["pmtg_enc"]
    assert b["stopped_after"] == 1 and b["state"][".tg"] == a["state"][".tg"]
    # test_sharding's tolerances for ARS: the policy and the normaliser to 1e-3.
    _close(a["state"][".ars.policy_params"], b["state"][".ars.policy_params"], 1e-3, 1e-4, "policy")
    _close(
        a["state"][".ars.normalizer.mean"], b["state"][".ars.normalizer.mean"], 1e-3, 1e-4, "obs"
    )
    for t, m in a["evaluation"].items():  # 80 worlds over the 4 devices
        assert abs(b["evaluation"][t] - m) <= 1e-2 * abs(m) + 1e-3, (t, m, b["evaluation"])


# ---------------------------------------------------------------- the primitives, 4 processes
PRIMITIVES = r"""
import json, sys
n, i, port = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
from eetg_jax import multihost
multihost.initialize(multihost.DistributedConfig(f"localhost:{port}", n, i))
import jax, jax.numpy as jnp, numpy as np
from eetg_jax import sharding

out = {"lead": multihost.is_lead()}
out["value"] = multihost.lead_value(lambda: {"process": jax.process_index()})
try:
    multihost.lead_value(lambda: (_ for _ in ()).throw(FileNotFoundError("no run here")))
except FileNotFoundError as e:
    out["error"] = str(e)
out["broadcast"] = multihost.broadcast({"a": np.full(3, float(i)), "n": 7})["a"].tolist()
mesh = sharding.device_mesh(n, {"batch": 8})
out["mesh"] = [d.process_index for d in mesh.devices.flat]
x = jax.jit(lambda k: sharding.constrain_population(jax.random.uniform(k, (8,)), mesh))(
    jax.random.key(1))
out["sharded"] = x.is_fully_addressable
out["gathered"] = multihost.to_host(x).tolist()
out["local"] = jax.random.uniform(jax.random.key(1), (8,)).tolist()
try:
    sharding.device_mesh(n + 1, {})
except ValueError as e:
    out["mesh_error"] = str(e)
print("RESULT " + json.dumps(out))
"""


@pytest.mark.multiprocess
def test_four_processes_share_values_through_jax_collectives():
    res = [_result(o) for o in _launch(PRIMITIVES, 4, [], timeout=600)]
    assert [r["lead"] for r in res] == [True, False, False, False]
    assert all(r["value"] == {"process": 0} for r in res)  # process 0's reading, everywhere
    assert all(r["error"] == "no run here" for r in res)  # its error too
    assert all(r["broadcast"] == [0.0, 0.0, 0.0] for r in res)
    assert res[0]["mesh"] == [0, 1, 2, 3]  # one device from each process, in order
    assert not res[0]["sharded"]  # split over the processes, gathered whole:
    assert all(r["gathered"] == res[0]["local"] for r in res)
    assert "num_devices=5 in a run of 4 processes" in res[0]["mesh_error"]


# A peer that dies (process 1 exits in the middle of a loop of collectives) or hangs
# (it sleeps, alive, its heartbeats going on), run as a command of the CLI: its error
# handling prints one message and exits without waiting for the dead.
BAD_PEER = r"""
import os, sys, time
n, i, port, how = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
import eetg_jax.cli as cli
from eetg_jax import multihost


def command(argv):
    peers = multihost.DistributedConfig(f"localhost:{port}", 2, i, heartbeat_timeout=60,
                                        collective_timeout=8)
    multihost.initialize(peers)
    import numpy as np
    for step in range(1000):
        if i == 1 and step == 3:
            if how == "exit":
                os._exit(3)  # killed: no shutdown, no goodbye
            time.sleep(120)  # stuck, but alive
        multihost.broadcast(np.arange(4.0))
        time.sleep(0.2)


cli.command_main = lambda name: command
sys.exit(cli.main(["evaluate"]))
"""


@pytest.mark.multiprocess
def test_a_dead_peer_stops_the_others_with_an_error_not_a_hang():
    (rc0, _, err0, t0), (rc1, _, _, t1) = _launch(BAD_PEER, 2, ["exit"], timeout=300)
    assert rc1 == 3
    assert rc0 == 2, err0[-2000:]  # the CLI's error exit, not a crash, not a hang
    # Its collective failed on the closed connection at once: neither the heartbeat
    # timeout (60 s here) nor the shutdown barrier's 300 s were waited for.
    assert t0 - t1 < 30, f"process 0 stopped {t0 - t1:.0f} s after its peer"
    assert "error: " in err0 and "when one process stops, every process stops" in err0
    assert "--resume" in err0


@pytest.mark.multiprocess
def test_a_hung_peer_fails_the_collective_after_its_timeout():
    (rc0, _, err0, t0), (rc1, _, _, t1) = _launch(BAD_PEER, 2, ["sleep"], timeout=300)
    # Process 0 gives up after --collective-timeout (8 s), long before the peer wakes
    # (120 s); with process 0 goes the coordinator, and JAX ends the sleeping peer too.
    assert rc0 == 2 and "Timed out waiting 8000ms" in err0, err0[-2000:]
    assert t0 < 100, f"process 0 took {t0:.0f} s"
    assert rc1 != 0 and t1 < 110, (rc1, t1)


# A peer that freezes (SIGSTOP: its heartbeats stop too, as when a host vanishes without
# closing its connections): JAX's coordination service declares it dead after the
# heartbeat timeout and ends the others; no collective waits for it forever.
FROZEN_PEER = r"""
import os, signal, sys, time
n, i, port = sys.argv[1], int(sys.argv[2]), sys.argv[3]
from eetg_jax import multihost
multihost.initialize(multihost.DistributedConfig(f"localhost:{port}", 2, i, heartbeat_timeout=5))
import numpy as np
for step in range(1000):
    if i == 1 and step == 3:
        os.kill(os.getpid(), signal.SIGSTOP)
    multihost.broadcast(np.arange(4.0))
    time.sleep(0.2)
"""


@pytest.mark.multiprocess
def test_a_frozen_peer_is_declared_dead_after_the_heartbeat_timeout():
    port = str(_free_port())
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", FROZEN_PEER, "2", str(i), port],
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        _, err0 = procs[0].communicate(timeout=240)  # 5 s of missed heartbeats, not forever
    finally:
        procs[1].kill()
        procs[1].communicate()
    assert procs[0].returncode != 0
    assert "stopped sending heartbeats" in err0 and "another task died" in err0, err0[-2000:]


@pytest.mark.multiprocess
def test_bench_times_each_process_and_all(tmp_path):
    """bench --processes 1,2: each count in its own local job; steps/s per process, in
    all, and the efficiency against one process."""
    out = tmp_path / "scaling.json"
    cmd = [sys.executable, "-m", "eetg_jax", "bench", "--processes", "1,2", "--batch-sizes", "8"]
    cmd += ["--seconds", "0.05", "--repeats", "1", "--backends", "c", "--json", str(out)]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    points = json.loads(out.read_text())["scaling"]
    assert [(p["processes"], p["devices"], p["backend"]) for p in points] == [
        (1, 1, "c"),
        (2, 2, "c"),
    ]
    one, two = points
    assert [q["worlds"] for q in two["per_process"]] == [4, 4]
    assert one["efficiency"] == 1.0 and two["efficiency"] > 0
    # In all: every world over the slowest process's time.
    slowest = max(q["best_s"] for q in two["per_process"])
    assert two["steps_per_s"] == pytest.approx(two["physics_steps"] / slowest)
    assert "efficiency" in r.stdout and "per process" in r.stdout


# ---------------------------------------------------------------- no subprocess
def test_one_process_without_flags_or_environment():
    assert multihost.init_config(environ={}) is None
    assert multihost.init_config(num_processes=1, environ={}) is None
    assert (
        multihost.init_config(
            environ={
                "SLURM_NTASKS": "1",
                "SLURM_JOB_ID": "5",
                "SLURM_STEP_NODELIST": "n1",
                "SLURM_PROCID": "0",
            }
        )
        is None
    )


def test_flags_then_our_variables_then_the_launchers():
    c = multihost.init_config("localhost:1234", 2, 1, environ={})
    assert (c.coordinator, c.num_processes, c.process_id, c.source) == (
        "localhost:1234",
        2,
        1,
        "flags",
    )
    c = multihost.init_config(None, 2, 0, environ={"JAX_COORDINATOR_ADDRESS": "h:9"})
    assert c.coordinator == "h:9"
    env = {"EETG_COORDINATOR": "h:1", "EETG_NUM_PROCESSES": "4", "EETG_PROCESS_ID": "3"}
    c = multihost.init_config(environ=env)
    assert (c.coordinator, c.num_processes, c.process_id) == ("h:1", 4, 3)
    slurm = {
        "SLURM_NTASKS": "8",
        "SLURM_JOB_ID": "5",
        "SLURM_STEP_NODELIST": "n[1-2]",
        "SLURM_PROCID": "3",
    }
    c = multihost.init_config(environ=slurm)  # jax.distributed reads SLURM's values itself
    assert (c.coordinator, c.num_processes, c.process_id, c.source) == (None, None, None, "SLURM")
    c = multihost.init_config(environ={"OMPI_COMM_WORLD_SIZE": "2", "OMPI_COMM_WORLD_RANK": "1"})
    assert c.source == "Open MPI"


@pytest.mark.parametrize(
    "kw, env, match",
    [
        (dict(num_processes=2, process_id=0), {}, "missing --coordinator"),
        (dict(coordinator="h:1", num_processes=2), {}, "missing --process-id"),
        (
            dict(coordinator="h:1", num_processes=2, process_id=2),
            {},
            r"--process-id 2: allowed 0\.\.1",
        ),
        (dict(coordinator="nohost", num_processes=2, process_id=0), {}, "give HOST:PORT"),
        ({}, {"EETG_COORDINATOR": "h:1"}, "missing EETG_NUM_PROCESSES, EETG_PROCESS_ID"),
        (
            {},
            {"EETG_COORDINATOR": "h:1", "EETG_NUM_PROCESSES": "two", "EETG_PROCESS_ID": "0"},
            "EETG_NUM_PROCESSES='two' is not an integer",
        ),
    ],
)
def test_bad_configurations_name_the_value(kw, env, match):
    with pytest.raises(ValueError, match=match):
        multihost.init_config(**kw, environ=env)


def test_the_commands_do_not_start_jax_before_joining():
    """jax.distributed.initialize must come before any JAX call: importing a command and
    resolving its configuration (what runs before start_processes) must not start JAX."""
    script = (
        "from eetg_jax.cli import baselines, eetg, evaluate\n"
        "from eetg_jax import driver\n"
        "from eetg_jax.algorithms.registry import ALGORITHMS\n"
        "for n in ALGORITHMS: driver.resolve_config(n, 'small')\n"
        "from jax._src import xla_bridge\n"
        "print(xla_bridge.backends_are_initialized())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], env=_env(), capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "False"


def test_cli_refuses_half_a_distributed_configuration(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "eetg_jax",
            "eetg",
            "--run-dir",
            str(tmp_path / "r"),
            "--num-processes",
            "2",
            "--process-id",
            "0",
        ],
        env={k: v for k, v in _env().items() if k != "JAX_COORDINATOR_ADDRESS"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 2
    assert "missing --coordinator" in out.stderr
    assert not Path(tmp_path / "r").exists()
