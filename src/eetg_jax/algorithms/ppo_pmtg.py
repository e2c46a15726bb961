"""PPO-PMTG: PMTG (Enc.)'s residual policy on its one fixed TG, trained by brax's PPO on
the grid as a brax env (envs/a1/brax_env.py) instead of by ARS.

The world, action and reward are PMTG (Enc.)'s: every reset draws a cell uniformly with
the paper's parameter noise, the policy observes the Enc. observation (robot state, TG
phase, frequencies and parameters, the cell's one-hot) and outputs the 12 foot-position
residuals and 4 per-leg frequency offsets. The networks, loss, unroll and observation
normaliser are brax's PPO (``ppo_networks``, ``ppo_losses.compute_ppo_loss``,
``acting.generate_unroll``, ``running_statistics``), with the hyper-parameters of
MuJoCo Playground's Go1 joystick (docs/choices.md, "PPO-PMTG").

A chunk is ``ppo_chunk`` of ``ppo.train``'s training steps from a fresh batch of
``num_envs`` worlds: brax's own ``training_epoch`` (same key splits, unroll, normaliser
update and SGD), after which ``ppo.train`` with ``num_resets_per_eval`` resets its
worlds too. The loop is composed here rather than called through ``ppo.train`` because
``ppo.train`` cannot continue a run: it takes the normaliser and network parameters back
(``restore_params``) but neither Adam's moments nor the step count, so a run killed and
restarted there would not end where an uninterrupted one ends. Here the run state is
brax's PPO ``TrainingState``, checkpointed after every chunk (run_io), and a resumed run
ends bit for bit where an uninterrupted one does (tests/test_ppo_pmtg.py).

Budget: PPO spends environment steps, not episodes. ``policy_episodes`` is read as
episodes of ``env.episode_steps`` control steps each, ``policy_episodes x episode_steps``
steps in all; a chunk's ``evaluations`` is its steps over ``episode_steps`` (whole, by
``validate``). Episodes that end by a fall are shorter, so PPO starts more episodes than
that (``ppo/episodes_ended`` counts them) on no more steps than the ARS baselines' full
episodes would take.

Deployment is the paper's protocol (evaluation.Deployment): the mean action (tanh of the
Gaussian's mean, brax's ``deterministic=True``) of the trained policy in the 80 cells x R.
"""

# brax's TrainingState, PPONetworkParams and running statistics are flax struct dataclasses
# and its PPO helpers carry loose annotations: pyright sees neither their fields nor their
# functions' real types, so these rules are off in this file only.
# pyright: reportCallIssue=false, reportArgumentType=false, reportAttributeAccessIssue=false

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.envs.wrappers import training as brax_training
from brax.training import acting, gradients, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo.train import TrainingState
from flax import struct
from jax.flatten_util import ravel_pytree

from eetg_jax import tg
from eetg_jax.algorithms import base, deployment, fixed_eval
from eetg_jax.algorithms.pmtg import FIXED_TG
from eetg_jax.config import COUNT, FRACTION, NON_NEGATIVE, POSITIVE, EnvConfig, Range, check_ranges
from eetg_jax.envs.a1.brax_env import GridEnv
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.envs.a1.terrain import NUM_CELLS
from eetg_jax.es import ars
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import POLICY_OPTIMISATION, Phase

# A power of two: the deployed policy reads obs / RAW_SCALE through ARS's clipped
# normaliser (identity mean, std RAW_SCALE) and multiplies it back, exactly, so it sees
# the raw observation PPO trained on (ARS's clip at +-5 then bites only past 5 x 1024).
RAW_SCALE = 1024.0


DISTRIBUTIONS = ("tanh_normal", "normal")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """brax PPO's hyper-parameters, named as ``ppo.train`` names them. A training step
    collects ``batch_size x num_minibatches`` unrolls of ``unroll_length`` steps
    (``num_envs`` worlds), then makes ``num_updates_per_batch`` passes of
    ``num_minibatches`` SGD steps over them."""

    num_envs: int = 32
    unroll_length: int = 20
    batch_size: int = 32
    num_minibatches: int = 4
    num_updates_per_batch: int = 4
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    discounting: float = 0.97
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.3
    max_grad_norm: float = 1.0  # 0: no clipping
    reward_scaling: float = 1.0
    normalize_observations: bool = True
    policy_hidden: tuple[int, ...] = (512, 256, 128)
    value_hidden: tuple[int, ...] = (512, 256, 128)
    # brax's action distribution: "tanh_normal" (Playground's; its std is softplus of the
    # policy's outputs, 0.69 at a zero output), or "normal" with a learnt std starting at
    # init_noise_std (the env clips its actions to [-1, 1]); init_noise_std acts only there.
    distribution_type: str = "tanh_normal"
    init_noise_std: float = 1.0
    # The policy's output layer (its mean, and under tanh_normal its std's logits) scaled
    # by this at initialisation: 1 is brax's own init, whose random mean moves the feet
    # from the first step; 0.01 starts near the plain TG, as the ARS baselines start at it
    # (Andrychowicz et al. 2021, "What Matters in On-Policy Reinforcement Learning?",
    # recommend a 100x smaller last policy layer).
    policy_init_scale: float = 1.0

    def __post_init__(self):
        check_ranges(
            self,
            "ppo.",
            {
                "num_envs": COUNT,
                "unroll_length": COUNT,
                "batch_size": COUNT,
                "num_minibatches": COUNT,
                "num_updates_per_batch": COUNT,
                "learning_rate": POSITIVE,
                "entropy_cost": NON_NEGATIVE,
                "discounting": FRACTION,
                "gae_lambda": FRACTION,
                "clipping_epsilon": POSITIVE,
                "max_grad_norm": NON_NEGATIVE,
                "reward_scaling": POSITIVE,
                "policy_hidden": Range(1, 65536),
                "value_hidden": Range(1, 65536),
                "init_noise_std": POSITIVE,
                "policy_init_scale": FRACTION,
            },
        )
        if self.distribution_type not in DISTRIBUTIONS:
            raise ValueError(
                f"config key ppo.distribution_type={self.distribution_type!r}: expected one "
                f"of {', '.join(DISTRIBUTIONS)}"
            )
        if self.distribution_type == "tanh_normal" and self.init_noise_std != 1.0:
            raise ValueError(
                f"config key ppo.init_noise_std={self.init_noise_std:g} acts only with "
                "ppo.distribution_type=normal (brax's tanh_normal takes its std from the "
                "policy's outputs)"
            )
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(
                f"ppo.batch_size x ppo.num_minibatches = {self.batch_size * self.num_minibatches}"
                f" is not a multiple of ppo.num_envs={self.num_envs} (as ppo.train asks)"
            )

    @property
    def env_steps_per_training_step(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length

    @property
    def unrolls_per_env(self) -> int:
        return self.batch_size * self.num_minibatches // self.num_envs

    def train_kwargs(self) -> dict[str, Any]:
        """These hyper-parameters as keyword arguments of brax's own ``ppo.train`` (its
        networks included), to run it unchanged on a GridEnv."""
        names = (
            "num_envs", "unroll_length", "batch_size", "num_minibatches",
            "num_updates_per_batch", "learning_rate", "entropy_cost", "discounting",
            "gae_lambda", "clipping_epsilon", "reward_scaling", "normalize_observations",
        )  # fmt: skip
        return {
            **{k: getattr(self, k) for k in names},
            "max_grad_norm": self.max_grad_norm or None,  # 0 here, None in brax: no clipping
            "network_factory": functools.partial(
                ppo_networks.make_ppo_networks, **self.network_kwargs()
            ),
        }

    def network_kwargs(self) -> dict[str, Any]:
        """``ppo_networks.make_ppo_networks``' keyword arguments of these settings."""
        return {
            "policy_hidden_layer_sizes": self.policy_hidden,
            "value_hidden_layer_sizes": self.value_hidden,
            "distribution_type": self.distribution_type,
            "init_noise_std": self.init_noise_std,
        }


# The CPU smoke size (tests/test_ppo_pmtg.py, experiments/ppo_pmtg_cpu_timing.py): 4 worlds,
# 5-step unrolls, 16-unit networks, 40 environment steps a training step.
SMOKE_PPO = PPOConfig(
    num_envs=4,
    unroll_length=5,
    batch_size=4,
    num_minibatches=2,
    num_updates_per_batch=2,
    policy_hidden=(16, 16),
    value_hidden=(16, 16),
)


def device_put_replicated(x: Any, devices: list) -> Any:
    """The JAX migration guide's drop-in for ``jax.device_put_replicated`` (removed in jax
    0.10.0, still called by brax 0.14.2's ``ppo.train``: google/brax#671); set it on ``jax``
    before calling ``ppo.train``."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devices), ("d",))
    sharding = NamedSharding(mesh, PartitionSpec("d"))
    return jax.tree.map(lambda y: jax.device_put(jnp.stack([y] * len(devices)), sharding), x)


@dataclasses.dataclass(frozen=True)
class PPOPMTGConfig:
    """A PPO-PMTG run; saved as config.json. ``policy_episodes`` is the budget in
    episodes of ``env.episode_steps`` steps (module docstring); ``ppo_chunk`` training
    steps a chunk (one checkpoint, one history row, one fresh batch of worlds)."""

    env: EnvConfig = EnvConfig(episode_seconds=2.0, env_encoding=True, backend="mjx")
    ppo: PPOConfig = PPOConfig()
    tg: str = FIXED_TG
    noise: bool = True  # the paper's parameter noise in training (as ARS's)
    tg_episodes: int = 0
    policy_episodes: int = 1_024
    ppo_chunk: int = 15
    num_devices: int = 1
    eval_replications: int = 2
    eval_batch: int = 160
    fixed_eval_replications: int = 1  # training curves on a fixed set (0 = off; fixed_eval.py)
    fixed_eval_every: int = 1
    seed: int = 0

    def __post_init__(self):
        base.check_run(self)
        check_ranges(self, "", {"ppo_chunk": Range(1, 100_000)})
        tg.parse_tg(self.tg)  # ValueError naming the bad TG parameter

    def validate(self) -> None:
        """What a run of this config needs (checked on the final config, before anything
        is written): MJX, one device, and chunks of whole episodes inside the budget."""
        if self.env.backend != "mjx":
            raise ValueError(
                f"env.backend={self.env.backend}: PPO steps the worlds one control step at a "
                "time through brax's wrappers, which only MJX does; use env.backend=mjx"
            )
        if self.num_devices != 1:
            raise ValueError(
                f"num_devices={self.num_devices}: PPO-PMTG runs on one device (brax's pmap "
                "over several is not wired in)"
            )
        if self.tg_episodes:
            raise ValueError(f"tg_episodes={self.tg_episodes}: PPO-PMTG has no TG phase (0)")
        chunks, size = self.ppo_plan()
        steps = self.env.episode_steps
        if chunks == 0:
            raise ValueError(
                f"policy_episodes={self.policy_episodes} ({self.policy_episodes * steps} steps) "
                f"holds no PPO training step of {self.ppo.env_steps_per_training_step} steps; "
                "raise policy_episodes (or --budget-scale) or shrink ppo.batch_size"
            )
        if (size * self.ppo.env_steps_per_training_step) % steps:
            raise ValueError(
                f"a chunk of {size} training steps x {self.ppo.env_steps_per_training_step} is "
                f"not a whole number of {steps}-step episodes; change ppo_chunk (or the "
                "unroll, batch or episode length)"
            )

    def ppo_plan(self) -> tuple[int, int]:
        """(chunks, training steps per chunk) inside the budget."""
        budget = self.policy_episodes * self.env.episode_steps
        return base.chunk_plan(budget // self.ppo.env_steps_per_training_step, self.ppo_chunk)

    def chunk_episodes(self) -> int:
        """Episodes (of episode_steps steps) one chunk spends."""
        size = self.ppo_plan()[1]
        return size * self.ppo.env_steps_per_training_step // self.env.episode_steps


def presets() -> dict[str, PPOPMTGConfig]:
    """``small`` (CPU; 32 worlds, 4 unrolls of 20 each a training step, a chunk of 15 =
    38,400 steps = 128 episodes of 5 s) and ``paper`` (one GPU: MuJoCo Playground's 8,192
    worlds, minibatches of 256 unrolls, 32 of them; a chunk of 15 = 2,457,600 steps =
    8,192 episodes, each world one episode length a chunk), at EETG's Table I episodes."""
    env = EnvConfig(episode_seconds=base.EPISODE_SECONDS, env_encoding=True, backend="mjx")
    # The small preset starts near its TG with little action noise: the foot-smoothness
    # term costs about 16 sigma^2 a step under Gaussian action noise sigma, above the step's
    # best reward (0.12) from sigma = 0.09, so brax's start (mean random, std 0.69) teaches
    # PPO to fall early (measured at this budget: docs/choices.md, "PPO-PMTG").
    start = PPOConfig(distribution_type="normal", init_noise_std=0.03, policy_init_scale=0.01)
    small = PPOPMTGConfig(env=env, ppo=start)
    paper = dataclasses.replace(
        small,
        ppo=dataclasses.replace(PPOConfig(), num_envs=8192, batch_size=256, num_minibatches=32),
        policy_episodes=base.PAPER_BUDGETS["ppo_pmtg"][1],
        eval_replications=20,
        eval_batch=1600,
        fixed_eval_every=5,  # 122 of the 609 chunks: 9,760 episodes (+80, the TG alone), 0.2 %
    )
    return {"small": small, "paper": paper}


@struct.dataclass
class PPOState:
    """PPO-PMTG's run state: its TG ([5]) and brax PPO's TrainingState (optimiser state,
    policy and value parameters, observation normaliser, environment steps)."""

    tg: jax.Array
    ppo: TrainingState


@dataclasses.dataclass(frozen=True)
class Pieces:
    env: A1Env  # the grid env's A1 (MJX): what deployment and the fixed set roll out
    grid: GridEnv
    networks: ppo_networks.PPONetworks
    deploy_net: PolicyNetwork  # the trained policy's mean action, on flat parameters
    optimizer: optax.GradientTransformation
    chunk: Any  # jitted chunk(key, TrainingState) -> (TrainingState, metrics)
    fixed_eval: fixed_eval.FixedEval | None = None
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)  # how to initialise


def build(cfg: PPOPMTGConfig) -> Pieces:
    grid = GridEnv(cfg.env, tg.parse_tg(cfg.tg), noise=cfg.noise)
    p = cfg.ppo
    normalize = (
        running_statistics.normalize
        if p.normalize_observations
        else types.identity_observation_preprocessor
    )
    nets = ppo_networks.make_ppo_networks(
        grid.observation_size,
        grid.action_size,
        preprocess_observations_fn=normalize,
        **p.network_kwargs(),
    )
    adam = optax.adam(learning_rate=p.learning_rate)
    optimizer = (
        optax.chain(optax.clip_by_global_norm(p.max_grad_norm), adam) if p.max_grad_norm else adam
    )
    net = deploy_network(nets, grid.observation_size)
    steps = cfg.ppo_plan()[1]
    chunk = jax.jit(functools.partial(_chunk, grid, nets, optimizer, p, steps))
    fixed = fixed_eval.FixedEval.build(
        grid.a1, net, cfg.fixed_eval_replications, cfg.eval_batch, cfg.num_devices
    )
    return Pieces(grid.a1, grid, nets, net, optimizer, chunk, fixed, p)


def initial_state(cfg: PPOPMTGConfig, pieces: Pieces) -> PPOState:
    return PPOState(
        jnp.asarray(tg.parse_tg(cfg.tg)), init_training_state(pieces, jax.random.PRNGKey(0))
    )


def init_training_state(pieces: Pieces, global_key: jax.Array) -> TrainingState:
    """A fresh TrainingState, as ``ppo.train`` makes it from its raw ``global_key``."""
    key_policy, key_value = jax.random.split(global_key)
    policy = pieces.networks.policy_network.init(key_policy)
    params = ppo_losses.PPONetworkParams(
        policy=scale_output_layer(policy, pieces.ppo),
        value=pieces.networks.value_network.init(key_value),
    )
    obs = specs.Array((pieces.grid.observation_size,), jnp.dtype("float32"))
    return TrainingState(
        optimizer_state=pieces.optimizer.init(params),
        params=params,
        normalizer_params=running_statistics.init_state(obs),
        env_steps=types.UInt64(hi=0, lo=0),
    )


def scale_output_layer(policy_params, p: PPOConfig):
    """brax's policy parameters with the output layer's kernel and bias times
    ``p.policy_init_scale`` (brax 0.14's names: the MLP's last ``hidden_N`` under
    tanh_normal, the mean head ``Dense_0`` under normal, whose std parameter stays)."""
    if p.policy_init_scale == 1.0:
        return policy_params
    name = "Dense_0" if p.distribution_type == "normal" else f"hidden_{len(p.policy_hidden)}"
    layers = dict(policy_params["params"])
    if name not in layers:
        raise KeyError(f"brax's policy network has no output layer {name!r}: {sorted(layers)}")
    layers[name] = jax.tree.map(lambda w: w * p.policy_init_scale, layers[name])
    return {**policy_params, "params": layers}


def make_phases(cfg: PPOPMTGConfig, pieces: Pieces) -> list[Phase]:
    chunks, _ = cfg.ppo_plan()

    def start(key, state):
        ts = init_training_state(pieces, jax.random.key_data(key))
        return PPOState(jnp.asarray(tg.parse_tg(cfg.tg)), ts)

    def chunk(key, state):
        ts, metrics = pieces.chunk(key, state.ppo)
        return state.replace(ppo=ts), {**metrics, "evaluations": cfg.chunk_episodes()}

    phase = Phase("ppo", POLICY_OPTIMISATION, chunks, start, chunk, cfg.chunk_episodes())
    controller = functools.partial(_controller, pieces)
    return fixed_eval.wrap_phases(
        pieces.fixed_eval, cfg.seed, [(phase, controller)], cfg.fixed_eval_every
    )


def deploy(cfg: PPOPMTGConfig, pieces: Pieces, state: PPOState, replications: int, extras=False):
    """The TG with the trained policy's mean action, by the paper's protocol: [80, R]."""
    view = deployable(pieces, state.ppo)
    genotypes = jnp.broadcast_to(state.tg, (NUM_CELLS, tg.GENOTYPE_SIZE))
    return deployment.deploy_shared(
        pieces.env,
        pieces.deploy_net,
        genotypes,
        (view.policy_params, view.normalizer),
        replications,
        cfg.eval_batch,
        cfg.num_devices,
        cfg.seed,
        extras,
    )


# ---------------------------------------------------------------- deployment
def deploy_network(nets: ppo_networks.PPONetworks, obs_size: int) -> PolicyNetwork:
    """The PPO policy's mean action as a PolicyNetwork on flat parameters [obs mean, obs
    std, policy parameters], reading obs / RAW_SCALE (``deployable``'s normaliser)."""
    template = (
        jnp.zeros(obs_size),
        jnp.ones(obs_size),
        nets.policy_network.init(jax.random.PRNGKey(0)),
    )
    _, unravel = ravel_pytree(template)

    def init(key):
        return ravel_pytree(
            (
                jnp.zeros(obs_size),
                jnp.ones(obs_size),
                nets.policy_network.init(jax.random.key_data(key)),
            )
        )[0]

    def apply(flat, scaled_obs):
        mean, std, params = unravel(flat)
        norm = running_statistics.NestedMeanStd(mean=mean, std=std)  # pyright: ignore[reportCallIssue]
        logits = nets.policy_network.apply(norm, params, scaled_obs * RAW_SCALE)
        return nets.parametric_action_distribution.mode(logits)

    return PolicyNetwork(init=init, apply=apply, num_params=int(ravel_pytree(template)[0].size))


def deployable(pieces: Pieces, ts: TrainingState) -> ars.ARSState:
    """The trained policy as the ARS state the deployment and the fixed set take: flat
    parameters for ``deploy_network`` and the RAW_SCALE normaliser."""
    n = ts.normalizer_params
    flat, _ = ravel_pytree((n.mean, n.std, ts.params.policy))
    obs = pieces.grid.observation_size
    norm = running_statistics.init_state(specs.Array((obs,), jnp.float32))
    norm = norm.replace(mean=jnp.zeros(obs), std=jnp.full(obs, RAW_SCALE))
    return ars.ARSState(flat, norm, jnp.int32(0))  # pyright: ignore[reportCallIssue]


def _controller(pieces: Pieces, state: PPOState):
    return state.tg, deployable(pieces, state.ppo)


# ------------------------------------------------------------------ training
def _chunk(grid: GridEnv, nets, optimizer, p: PPOConfig, num_steps: int, key, ts: TrainingState):
    """``num_steps`` of ppo.train's training steps (its ``training_epoch``) on a fresh
    batch of ``p.num_envs`` worlds drawn from ``key``."""
    env = brax_training.wrap(grid, episode_length=grid.episode_steps)
    key_reset, key_epoch = jax.random.split(jax.random.key_data(key))
    env_state = env.reset(jax.random.split(key_reset, p.num_envs))
    ts, env_state, metrics = training_epoch(
        env, nets, optimizer, p, num_steps, ts, env_state, key_epoch
    )
    return ts, metrics


def training_epoch(env, nets, optimizer, p: PPOConfig, num_steps: int, ts, env_state, key):
    """brax ppo.train's ``training_epoch`` (one device, no pmap axis): ``num_steps``
    training steps from ``(ts, env_state)`` with brax's raw PRNG ``key``. Returns
    (TrainingState, env state, metrics: the losses averaged, the episodes that ended and
    their mean return, the steps)."""
    make_policy = ppo_networks.make_inference_fn(nets)
    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss,
        ppo_network=nets,
        entropy_cost=p.entropy_cost,
        discounting=p.discounting,
        reward_scaling=p.reward_scaling,
        gae_lambda=p.gae_lambda,
        clipping_epsilon=p.clipping_epsilon,
        normalize_advantage=True,
    )
    loss_and_pgrad = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=None, has_aux=True)

    def minibatch_step(carry, data, normalizer_params):
        opt_state, params, k = carry
        k, k_loss = jax.random.split(k)
        (_, metrics), grads = loss_and_pgrad(params, normalizer_params, data, k_loss)
        updates, opt_state = optimizer.update(grads, opt_state)
        return (opt_state, optax.apply_updates(params, updates), k), metrics

    def sgd_step(carry, _, data, normalizer_params):
        opt_state, params, k = carry
        k, k_perm, k_grad = jax.random.split(k, 3)

        def shuffle(x):
            x = jax.random.permutation(k_perm, x)
            return jnp.reshape(x, (p.num_minibatches, -1) + x.shape[1:])

        (opt_state, params, _), metrics = jax.lax.scan(
            functools.partial(minibatch_step, normalizer_params=normalizer_params),
            (opt_state, params, k_grad),
            jax.tree.map(shuffle, data),
            length=p.num_minibatches,
        )
        return (opt_state, params, k), metrics

    def training_step(carry, _):
        ts, state, k = carry
        key_sgd, key_unroll, new_key = jax.random.split(k, 3)
        policy = make_policy((ts.normalizer_params, ts.params.policy, ts.params.value))

        def unroll(c, _):
            s, kk = c
            kk, next_k = jax.random.split(kk)
            s, data = acting.generate_unroll(
                env,
                s,
                policy,
                kk,
                p.unroll_length,
                extra_fields=("truncation", "episode_metrics", "episode_done"),
            )
            return (s, next_k), data

        (state, _), data = jax.lax.scan(unroll, (state, key_unroll), (), length=p.unrolls_per_env)
        # [unrolls, unroll_length, envs] -> [unrolls x envs, unroll_length], as ppo.train
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 1, 2), data)
        data = jax.tree.map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
        normalizer_params = running_statistics.update(ts.normalizer_params, data.observation)
        (opt_state, params, _), metrics = jax.lax.scan(
            functools.partial(sgd_step, data=data, normalizer_params=normalizer_params),
            (ts.optimizer_state, ts.params, key_sgd),
            (),
            length=p.num_updates_per_batch,
        )
        ts = TrainingState(  # pyright: ignore[reportCallIssue]  # flax struct fields
            optimizer_state=opt_state,
            params=params,
            normalizer_params=normalizer_params,
            env_steps=ts.env_steps + p.env_steps_per_training_step,
        )
        extras = data.extras["state_extras"]
        ended = extras["episode_done"]
        metrics = jax.tree.map(jnp.mean, metrics)
        metrics["episodes_ended"] = jnp.sum(ended)
        metrics["return_sum"] = jnp.sum(extras["episode_metrics"]["sum_reward"] * ended)
        metrics["nan_sum"] = jnp.sum(extras["episode_metrics"]["nan"] * ended)
        return (ts, state, new_key), metrics

    (ts, env_state, _), m = jax.lax.scan(training_step, (ts, env_state, key), (), length=num_steps)
    ended = jnp.sum(m.pop("episodes_ended"))
    out = {f"ppo/{k}": jnp.mean(v) for k, v in m.items() if k not in ("return_sum", "nan_sum")}
    out["ppo/episodes_ended"] = ended
    out["ppo/mean_episode_return"] = jnp.sum(m["return_sum"]) / jnp.maximum(ended, 1.0)
    out["ppo/env_steps"] = jnp.float32(num_steps * p.env_steps_per_training_step)
    out["nan_episodes"] = jnp.sum(m["nan_sum"]).astype(jnp.int32)  # diverged, ended NaN
    return ts, env_state, out
