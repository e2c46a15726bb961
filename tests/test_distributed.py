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

from eetg_jax import bench, multihost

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


def _start(script: str, n: int, args: list[str], devices_per_process: int = 1):
    """Starts ``script`` as processes 0..n-1 of one job (n = 1: one plain process)."""
    port = str(_free_port())
    t0 = time.time()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, str(n), str(i), port, *args],
            env=_env(devices_per_process),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(n)
    ]
    return procs, t0


def _wait(started, timeout=None):
    """[(returncode, stdout, stderr, seconds until it ended)] of ``_start``'s processes,
    by process id."""
    procs, t0 = started

    def wait(p):
        stdout, stderr = p.communicate(timeout=timeout or SUBPROCESS_TIMEOUT)
        return p.returncode, stdout, stderr, time.time() - t0  # when this one ended

    with ThreadPoolExecutor(len(procs)) as pool:
        futures = [pool.submit(wait, p) for p in procs]
        try:
            return [f.result() for f in futures]
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise


def _launch(script: str, n: int, args: list[str], devices_per_process: int = 1, timeout=None):
    """``_start`` then ``_wait``."""
    return _wait(_start(script, n, args, devices_per_process), timeout)


def _result(outcome) -> dict:
    rc, stdout, stderr, _ = outcome
    assert rc == 0, stderr[-4000:]
    line = next(ln for ln in stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


# ---------------------------------------------------------------- training runs
# One job of 2 processes with 2 devices each runs every comparison (each process start,
# import and trace is paid once): MuJoCo C on one device a process (num_devices=2: C
# simulates on each process's cores), MJX on all 4. The one-process reference runs the same
# plan on one device, beside it. Process i's run directories live under ROOT/p<i>: process
# 0 must write its own, and the others must neither write theirs nor need to read one
# (they get everything from process 0), which a directory only process 0 has shows.
TRAIN = r"""
import json, sys
n, i, port, root = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
plan = json.loads(sys.argv[5])
from eetg_jax import multihost
if n > 1:
    multihost.initialize(multihost.DistributedConfig(f"localhost:{port}", n, i))
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
import jax
import numpy as np
from eetg_jax import bench, driver
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env

# 15-step episodes. EETG: 8 random cells, 1 MAP-Elites step of 8 offspring, 1 ARS
# iteration of 4 rollouts. PMTG (Enc.): 2 ARS iterations of 4 rollouts. PMTG (Ind.): 1 ARS
# iteration of 80 cells x 2 rollouts. The evaluation and the fixed set: 80 cells x 1.
TINY = {
    "eetg": ("tg_episodes=16", "policy_episodes=8", "me.batch_size=8", "me.init_fraction=0.1",
             "me_chunk=1", "ars.num_directions=2", "ars.top_directions=1", "ars_chunk=1"),
    "pmtg_enc": ("policy_episodes=8", "ars.num_directions=2", "ars.top_directions=1",
                 "ars_chunk=1"),
    "pmtg_ind": ("policy_episodes=160", "ars.num_directions=1", "ars.top_directions=1",
                 "ars_chunk=1"),
}
# The mechanics of processes, not physics: the cheaper contact solver (3 / 6, not
# EnvConfig's 10 / 20) keeps the episodes fast; both sides of each comparison use it.
SOLVER = {"solver_iterations": 3, "ls_iterations": 6}
out = {"processes": jax.process_count(), "devices": jax.device_count()}
for run in plan["runs"]:
    name, backend = run["algorithm"], run["backend"]
    # C: one device a process; MJX: every device.
    devices = jax.process_count() if backend == "c" else jax.device_count()
    sets = ("env.episode_seconds=0.25", f"env.backend={backend}", "eval_replications=1",
            "eval_batch=80", f"fixed_eval_replications={int(run['fixed_eval'])}",
            f"num_devices={devices}", *(f"env.{k}={v}" for k, v in SOLVER.items()))
    cfg = driver.resolve_config(name, "small", overrides=sets + TINY[name])
    pieces = ALGORITHMS[name].build(cfg)
    path = f"{root}/p{i}/{name}-{backend}"
    stopped = None
    if run["resume"]:  # stopped after its first chunk, then resumed
        stopped = driver.run_algorithm(name, cfg, path, progress=False, stop_after=1,
                                       evaluate=False, pieces=pieces)["stopped_after"]
    s = driver.run_algorithm(name, cfg, path, resume=run["resume"], progress=False,
                             evaluate=False, pieces=pieces)
    leaves = jax.tree_util.tree_leaves_with_path(multihost.to_host(s["state"]))
    res = out[f"{name}-{backend}"] = {
        "state": {jax.tree_util.keystr(p): np.nan_to_num(np.asarray(v, float), neginf=-1e9).tolist()
                  for p, v in leaves},
        "stopped_after": stopped,
        "devices": cfg.num_devices,
        "final": {k: v for k, v in s["final"].items() if k.startswith("fixed_eval/")},
    }
    if run["evaluate"]:  # the run's own config (its devices), from its checkpoint
        res["evaluation"] = driver.evaluate_run(path)["median_return"]
if plan.get("scaling"):  # bench --scaling's point: 8 C worlds over one device a process
    env = A1Env(EnvConfig(episode_seconds=0.05, backend="c", **SOLVER))
    out["scaling"] = bench.scaling_point(env, 8, 1, "random", 0)
print("RESULT " + json.dumps(out))
"""
PLAN = {
    "runs": [
        {
            "algorithm": "eetg",
            "backend": "c",
            "resume": True,
            "evaluate": False,
            "fixed_eval": True,
        },
        {
            "algorithm": "pmtg_ind",
            "backend": "c",
            "resume": False,
            "evaluate": True,
            "fixed_eval": False,
        },
        {
            "algorithm": "pmtg_enc",
            "backend": "mjx",
            "resume": True,
            "evaluate": True,
            "fixed_eval": False,
        },
    ],
    "scaling": True,
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The plan in one process (one device) and in 2 processes of 2 devices, side by side.
    (C programs hold a host callback, which JAX's persistent cache does not keep: each
    process compiles them; MJX's are cached, but each process traces them.)"""
    root = tmp_path_factory.mktemp("runs")
    plan = json.dumps(PLAN)
    one = _start(TRAIN, 1, [str(root / "one"), plan])
    two = _start(TRAIN, 2, [str(root / "two"), plan], devices_per_process=2)
    one, two = _wait(one), _wait(two)
    one, two = _result(one[0]), [_result(o) for o in two]
    (root / "results.json").write_text(json.dumps({"one": one, "two": two}))  # to inspect
    return root, one, two


def _close(a, b, rtol, atol, what):
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=atol, err_msg=what)


def _close_in_most_cells(a, b, what, tol=1e-3, allowed=4):
    """Rows (cells) equal to tol (relative, and absolute 1e-4) but for at most ``allowed``
    (test_sharding's rule for per-cell results: contact amplifies rounding in a few)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.all(np.abs(a - b) <= 1e-4 + tol * np.abs(b), axis=tuple(range(1, a.ndim)))
    assert ok.sum() >= len(ok) - allowed, f"{what}: cells {np.where(~ok)[0].tolist()} differ"


def _medians_close(a: dict, b: dict, tol: float):
    for t, m in a.items():
        assert abs(b[t] - m) <= tol * abs(m) + 1e-3, (t, m, b)


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_every_process_ends_with_the_same_whole_state(runs):
    _, one, two = runs
    assert [(r["processes"], r["devices"]) for r in (one, *two)] == [(1, 1), (2, 4), (2, 4)]
    assert two[0] == two[1]
    assert [two[0][k]["devices"] for k in ("eetg-c", "pmtg_ind-c", "pmtg_enc-mjx")] == [2, 2, 4]


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_eetg_over_two_c_processes_ends_where_one_process_ends(runs):
    _, one, two = runs
    a, b = one["eetg-c"], two[0]["eetg-c"]
    assert b["stopped_after"] == 1  # stopped after its first chunk, resumed from process 0's
    # MAP-Elites' open-loop episodes are C physics world by world, the same wherever a
    # world runs: the same grid, to the bit.
    me = ("genotypes", "fitnesses", "filled")
    for k in (*(f".me.repertoire.{k}" for k in me), ".me.generation"):
        assert b["state"][k] == a["state"][k], k
    # ARS's normaliser update rounds otherwise as a program over 2 processes (docs/
    # scaling.md, "Same numbers"), a few float32 ulps that contact amplifies:
    # test_sharding's tolerances. (Seen here: the policy to 3e-8; the observation mean's
    # worst element at 0.57 of this limit.)
    _close(a["state"][".ars.policy_params"], b["state"][".ars.policy_params"], 1e-3, 1e-4, "policy")
    _close(
        a["state"][".ars.normalizer.mean"], b["state"][".ars.normalizer.mean"], 1e-3, 1e-4, "obs"
    )
    # The fixed evaluation set after each chunk (the training curves): 80 worlds split
    # over the processes inside the training loop, the state read on every process.
    assert a["final"].keys() == b["final"].keys() and "fixed_eval/tg_mean_return" in a["final"]
    for k, m in a["final"].items():
        assert abs(b["final"][k] - m) <= 1e-3 * abs(m) + 1e-3, (k, m, b["final"][k])


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_a_per_cell_baseline_over_two_c_processes_ends_where_one_process_ends(runs):
    """PMTG (Ind.): 80 per-cell ARS vmapped over the (cells, pop) mesh, C per process,
    then its evaluation, 80 worlds split over the processes."""
    _, one, two = runs
    a, b = one["pmtg_ind-c"], two[0]["pmtg_ind-c"]
    assert b["state"][".tg"] == a["state"][".tg"]
    for k in (".ars.policy_params", ".ars.normalizer.mean"):
        _close_in_most_cells(b["state"][k], a["state"][k], k)
    _medians_close(a["evaluation"], b["evaluation"], 1e-3)


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_mjx_over_two_processes_of_two_devices_ends_where_one_device_ends(runs):
    """PMTG (Enc.) in MJX, SPMD over the 4 devices of 2 processes, stopped, resumed and
    evaluated (EETG's MJX chunks over devices are test_sharding's, in one process)."""
    _, one, two = runs
    a, b = one["pmtg_enc-mjx"], two[0]["pmtg_enc-mjx"]
    assert b["stopped_after"] == 1 and b["state"][".tg"] == a["state"][".tg"]
    _close(a["state"][".ars.policy_params"], b["state"][".ars.policy_params"], 1e-3, 1e-4, "policy")
    _close(
        a["state"][".ars.normalizer.mean"], b["state"][".ars.normalizer.mean"], 1e-3, 1e-4, "obs"
    )
    _medians_close(a["evaluation"], b["evaluation"], 1e-2)  # 80 worlds over the 4 devices


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_only_process_0_touches_the_run_directory(runs):
    root, _, _ = runs
    lead = root / "two" / "p0"
    for name in ("eetg-c", "pmtg_ind-c", "pmtg_enc-mjx"):
        files = {p.name for p in (lead / name).iterdir()}
        assert {"config.json", "history.csv", "summary.json", "checkpoints"} <= files, files
    assert (lead / "pmtg_ind-c" / "evaluation.npz").is_file()
    # Process 1 was given its own path, never created: it resumed and evaluated from
    # process 0's checkpoints without a directory of its own.
    assert not (root / "two" / "p1").exists()
    assert json.loads((lead / "eetg-c" / "summary.json").read_text())["processes"] == 2


@pytest.mark.multiprocess
@pytest.mark.multidevice
@pytest.mark.slow
def test_the_scaling_bench_times_each_process_and_all(runs):
    _, one, two = runs
    point = two[0]["scaling"]
    assert (point["processes"], point["devices"], point["backend"]) == (2, 2, "c")
    assert [q["worlds"] for q in point["per_process"]] == [4, 4]
    slowest = max(q["best_s"] for q in point["per_process"])  # in all: over the slowest
    assert point["steps_per_s"] == pytest.approx(point["physics_steps"] / slowest)
    p1, p2 = bench.scaling_efficiency([one["scaling"], point])
    assert p1["efficiency"] == 1.0
    assert p2["efficiency"] == pytest.approx(
        point["steps_per_s"] / 2 / one["scaling"]["steps_per_s"]
    )
    table = bench.scaling_report([one["scaling"], point])
    assert "efficiency" in table and "per process" in table


# ---------------------------------------------------------------- the CLI, as typed
# docs/scaling.md's plain loop through `python -m eetg_jax eetg`, whole (training, the
# evaluation, the elite walk check, the figures line), on the small preset's 5 s episodes
# with tiny budgets: 2 MAP-Elites steps of 8, 2 ARS iterations of 8 rollouts, R = 1.
CLI_SETS = (
    "tg_episodes=16",
    "policy_episodes=16",
    "me.batch_size=8",
    "me.init_fraction=0.1",
    "me_chunk=1",
    "ars.num_directions=4",
    "ars.top_directions=2",
    "ars_chunk=1",
    "env.c_threads=1",
    "eval_replications=1",
)


def _eetg_cli(cwds: list[Path], *extra: str):
    """``eetg --run-dir run`` as len(cwds) processes of one job on localhost (one: a plain
    process), process i started in cwds[i], as on a host of its own."""
    args = [sys.executable, "-m", "eetg_jax", "eetg", "--run-dir", "run", "--no-progress", *extra]
    for kv in CLI_SETS:
        args += ["--set", kv]
    n = len(cwds)
    port = str(_free_port())
    dist = ["--coordinator", f"localhost:{port}", "--num-processes", str(n), "--process-id"]
    for c in cwds:
        c.mkdir(exist_ok=True)
    # the suite's compile cache, not one under each process's own directory
    cache = os.environ.get("EETG_COMPILE_CACHE_DIR", str(Path.cwd() / ".cache" / "jax"))
    env = {**_env(), "EETG_COMPILE_CACHE_DIR": cache}
    return [
        subprocess.Popen(
            args + (dist + [str(i)] if n > 1 else []),
            cwd=c,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i, c in enumerate(cwds)
    ]


@pytest.mark.multiprocess
@pytest.mark.slow
def test_the_documented_two_process_command_runs_to_its_end(tmp_path):
    """Both processes exit 0 and process 0 writes the whole run; process 1, started in a
    directory of its own, never touches its run directory and prints nothing. The TG side
    equals the one-process run's to the bit, the policy's to rounding."""
    p0, p1, alone = tmp_path / "p0", tmp_path / "p1", tmp_path / "one"
    outs = _wait((_eetg_cli([p0, p1]) + _eetg_cli([alone]), time.time()))
    for rc, _, stderr, _ in outs:
        assert rc == 0, stderr[-4000:]
    lead, other, _ = (o[1] for o in outs)
    assert "Elites rolled out 5 s in their own cells" in lead and '"median_return"' in lead
    # process 1 is quiet (docs/scaling.md); gloo's C++ greets on stdout past Python
    assert [ln for ln in other.splitlines() if ln.strip() and not ln.startswith("[Gloo]")] == []
    assert not (p1 / "run").exists()
    two, one = (json.loads((d / "run" / "summary.json").read_text()) for d in (p0, alone))
    assert two["processes"] == 2 and "processes" not in one
    assert (p0 / "run" / "evaluation.npz").is_file()
    # MAP-Elites, the TGs alone and the elite walk: open-loop C physics world by world,
    # the same wherever a world runs.
    assert two["elite_fitness"] == one["elite_fitness"]
    assert two["elite_walk"] == one["elite_walk"]
    assert two["evaluation"]["median_return_tg_only"] == one["evaluation"]["median_return_tg_only"]
    # The policy: ARS's normaliser update rounds otherwise as a program over 2 processes
    # (docs/scaling.md, "Same numbers"), so the trained policies part in float32's last
    # bits (seen: 9e-8); their 5 s evaluation episodes, through contact, by more.
    # Typed again with --reuse (as make eetg does): process 0 finds the finished run and
    # tells process 1, which has no run directory to look at; both end, nothing trained.
    again = _wait((_eetg_cli([p0, p1], "--reuse"), time.time()))
    assert [o[0] for o in again] == [0, 0], again[1][2][-3000:]
    assert "the finished run of this configuration, reused" in again[0][1]
    a, b = (_last_checkpoint(d / "run")["ars"] for d in (alone, p0))
    _close(a["policy_params"], b["policy_params"], 1e-3, 1e-4, "policy")
    # the observation means in units of their std (test_sharding's measure: seen there
    # up to 0.023 where one rollout's contact went another way)
    z = np.abs(b["normalizer"]["mean"] - a["normalizer"]["mean"])
    z = z / np.maximum(a["normalizer"]["std"], 1e-3)
    assert z.max() <= 0.05, (z.max(), int(z.argmax()))


def _last_checkpoint(run: Path) -> dict:
    """The run's last checkpointed state, as orbax reads it without a template."""
    import orbax.checkpoint as ocp

    step = max(
        (p for p in (run / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    return ocp.PyTreeCheckpointer().restore(step / "state")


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


# ---------------------------------------------------------------- no subprocess
def test_bench_processes_starts_one_scaling_job_per_count_on_split_cores(monkeypatch):
    """``bench --processes``'s launcher, its processes faked (the scaling point itself is
    the ``runs`` job's): each count is one job of that many ``bench --scaling``, on this
    host's cores split between them, the user's options passed on, its own dropped."""

    from eetg_jax.cli import bench as bench_cli

    started = []

    class Failed:
        def __init__(self, cmd, **_):
            started.append(cmd)
            self.stderr = type("E", (), {"read": lambda _: f"boom {len(started)}"})()

        def wait(self):
            return 1

    monkeypatch.setattr(subprocess, "Popen", Failed)
    argv = ["--processes", "2,4", "--batch-sizes", "8", "--json=x.json", "--backends", "c"]
    with pytest.raises(ValueError, match="in 2 processes: process 0 failed: boom 2"):
        bench_cli.main(argv)
    assert len(started) == 2  # the first count's job, then the error: no second job
    cores = sorted(os.sched_getaffinity(0))
    for i, cmd in enumerate(started):
        assert cmd[1:4] == ["-m", "eetg_jax", "bench"] and "--scaling" in cmd, cmd
        assert cmd[4:8] == ["--batch-sizes", "8", "--backends", "c"], cmd  # no --processes
        assert not any(a.startswith("--json=") for a in cmd)  # its own --json, a temp file
        opt = dict(zip(cmd, cmd[1:], strict=False))
        assert opt["--num-processes"] == "2" and opt["--process-id"] == str(i)
        assert opt["--coordinator"].startswith("localhost:")
        mine = cores[i::2] if len(cores) >= 2 else cores
        assert opt["--cpu-cores"] == ",".join(map(str, mine))
    assert started[0][started[0].index("--coordinator") + 1] in started[1]  # one port
    with pytest.raises(ValueError, match="--processes starts local processes itself"):
        bench_cli.main(["--processes", "2", "--coordinator", "localhost:1"])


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
