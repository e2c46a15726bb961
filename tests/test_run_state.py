"""Typed run states keep the checkpoint layout of the dict carries they replaced, so
run directories saved before them still resume and evaluate."""

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd
from eetg_jax.algorithms.base import CMAPolicyState, GridPolicyState, TGPolicyState
from eetg_jax.es import ars
from eetg_jax.run_io import RunDir


def _ars(seed: float) -> ars.ARSState:
    state = ars.ars_init(jax.random.key(0), 3, 4, ars.ARSConfig(num_directions=2, top_directions=1))
    return state.replace(policy_params=jnp.full(4, seed, jnp.float32), iteration=jnp.int32(7))


def _me(seed: float) -> qd.MEState:
    rep = qd.init_repertoire(80, 5)
    rep = rep.replace(fitnesses=rep.fitnesses.at[3].set(seed), filled=rep.filled.at[3].set(True))
    return qd.MEState(rep, jnp.int32(2), jnp.int32(40))


def _same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_grid_state_restores_a_dict_checkpoint(tmp_path):
    old = {"me": _me(1.5), "ars": _ars(0.25)}  # the carry of runs saved before typed states
    run = RunDir(tmp_path / "run")
    run.save(1, old, {"position": [1, 0]})
    template = GridPolicyState(me=_me(0.0), ars=_ars(0.0))
    state, meta = RunDir(tmp_path / "run", resume=True).restore(template)
    assert isinstance(state, GridPolicyState) and meta["position"] == [1, 0]
    _same(state, GridPolicyState(**old))


def test_states_flatten_to_the_old_dict_key_paths():
    def paths(tree):
        return sorted(
            jax.tree_util.keystr(p).replace("['", ".").replace("']", "")
            for p, _ in jax.tree_util.tree_flatten_with_path(tree)[0]
        )

    tg = jnp.zeros(5)
    assert paths(GridPolicyState(me=_me(0), ars=_ars(0))) == paths({"me": _me(0), "ars": _ars(0)})
    assert paths(TGPolicyState(tg=tg, ars=_ars(0))) == paths({"tg": tg, "ars": _ars(0)})
    cma = {"mean": jnp.zeros(5)}
    assert paths(CMAPolicyState(cma=cma, tg=tg, ars=_ars(0))) == paths(
        {"cma": cma, "tg": tg, "ars": _ars(0)}
    )


def test_resume_accepts_a_config_saved_before_keys_were_added(tmp_path):
    """A run's config.json written before a config key existed (env.reward.form and
    pitch_rate came after the first runs) resumes: the missing key takes its default.
    A value that really differs is still refused."""
    import json

    import pytest

    from eetg_jax import config as cfgmod
    from eetg_jax import driver

    cfg = driver.resolve_config("pmtg_enc", "small", 0)
    saved = json.loads(json.dumps(cfgmod.to_dict(cfg)))
    del saved["env"]["reward"]["form"], saved["env"]["reward"]["pitch_rate"]
    run = RunDir(tmp_path / "run")
    run.write_json("config.json", {"algorithm": "pmtg_enc", **saved})
    current = json.loads(json.dumps(cfgmod.to_dict(cfg)))
    driver._check_resume(run, "pmtg_enc", current)
    current["seed"] = 3
    with pytest.raises(ValueError, match="differs from .* in: seed"):
        driver._check_resume(run, "pmtg_enc", current)
    run.write_json("config.json", {"algorithm": "pmtg_enc", **saved, "gone": 1})
    with pytest.raises(ValueError, match="not a configuration of 'pmtg_enc'"):
        driver._check_resume(run, "pmtg_enc", current)


def test_a_restored_state_reuses_the_compiled_chunk(tmp_path):
    """A resumed run calls the chunk function compiled for the fresh state: the restored
    leaves are uncommitted and keep their weak types (keys stay keys). Before, orbax's
    committed, strongly typed arrays made every chunk function compile again."""
    fresh = {
        "ars": _ars(0.5),
        "key": jax.random.key(4),
        "weak": jax.lax.broadcast(jnp.asarray(1.0), (3,)),  # weak, like evosax's leaves
        "strong": jnp.zeros(3),
    }
    assert fresh["weak"].weak_type and not fresh["strong"].weak_type
    chunk = jax.jit(lambda s: jax.tree.map(lambda x: x, s))
    saved = chunk(fresh)
    run = RunDir(tmp_path / "run")
    run.save(1, saved, {"position": [0, 0]})
    state, _ = RunDir(tmp_path / "run", resume=True).restore(fresh)
    _same(jax.tree.map(jax.random.key_data, state["key"]), jax.random.key_data(fresh["key"]))
    _same({**state, "key": None}, {**saved, "key": None})
    for x, t in zip(jax.tree.leaves(state), jax.tree.leaves(fresh), strict=True):
        if isinstance(t, jax.Array):  # (the ARS state also holds a Python float)
            weak = getattr(x, "weak_type", None), getattr(t, "weak_type", None)  # not on keys
            assert (x.committed, x.dtype, weak[0]) == (False, t.dtype, weak[1])
    chunk(state)
    assert chunk._cache_size() == 1
