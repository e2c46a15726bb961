"""Typed, frozen configurations with strict dict/CLI overrides.

Every choice the paper leaves open lives here, with the reason in docs/choices.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")  # the configs are dataclasses


class Range(NamedTuple):
    """Allowed values of one numeric config field: lo..hi (None: unbounded), lo excluded
    when ``lo_open``. Integer fields must hold ints, float fields finite numbers."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def describe(self) -> str:
        def f(x):
            return str(int(x)) if float(x).is_integer() else f"{x:g}"

        low = None if self.lo is None else f"{'>' if self.lo_open else '>='} {f(self.lo)}"
        if self.hi is None:
            return low or "any finite number"
        if low is None:
            return f"<= {f(self.hi)}"
        return f"{low} and <= {f(self.hi)}" if self.lo_open else f"{f(self.lo)}..{f(self.hi)}"

    def holds(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return self.hi is None or v <= self.hi


POSITIVE = Range(0.0, None, lo_open=True)
NON_NEGATIVE = Range(0.0)
FRACTION = Range(0.0, 1.0)
COUNT = Range(1)  # a positive integer


def check_ranges(cfg: Any, prefix: str, ranges: dict[str, Range]) -> None:
    """ValueError naming ``prefix + field``, the value and the allowed range for the first
    field of ``cfg`` outside its Range (elements of tuple fields are checked one by one).
    Called from the ``__post_init__`` of the frozen configs, so API users get it too."""
    types = {f.name: f.type for f in dataclasses.fields(cfg)}
    for name, rng in ranges.items():
        value = getattr(cfg, name)
        integer = "int" in str(types[name]) and "float" not in str(types[name])
        for v in value if isinstance(value, tuple) else (value,):
            ok = (
                isinstance(v, int) if integer else isinstance(v, (int, float))
            ) and not isinstance(v, bool)
            if not ok or not rng.holds(float(v)):
                kind = "integers" if integer else "numbers"
                raise ValueError(
                    f"config key {prefix}{name}={value!r} out of range; "
                    f"allowed: {kind} {rng.describe()}"
                )


REWARD_FORMS = ("tent", "gaussian")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Scales of the five terms of Eq. (2) plus the targets they track.

    ``form="tent"`` (default) is this project's reward; ``form="gaussian"`` is the
    precursor code's family (QD_PMTG ``tasks/control_velocity.py``: Gaussian velocity and
    yaw kernels, exp(-2|rate|) roll / pitch terms, L2 smoothness and L1 torque penalties),
    selected with ``--set env.reward=qd_pmtg`` (docs/choices.md compares the two).
    """

    # Tracking terms are concave in the velocity (a tent and a clipped parabola) so that
    # oscillating about the target never pays more than moving steadily at it.
    lin_vel: float = 0.1  # r_lv: 1 - |vx - target| / target (1 at the target, 0 at rest)
    yaw_rate: float = 0.02  # r_av_t: max(1 - (yaw rate / sigma)^2, -1), target 0
    ang_vel: float = 0.005  # r_av_p: roll/pitch-rate penalty
    smoothness: float = 0.025  # r_s: foot-target second difference penalty
    torque: float = 0.00002  # r_tp: sum of squared torques penalty
    target_vx: float = 0.3  # m/s, walking forward along +x
    yaw_rate_sigma: float = 1.0  # rad/s
    smoothness_scale: float = 0.01  # m; second differences are measured in this unit
    form: str = "tent"  # "tent" | "gaussian"
    pitch_rate: float = (
        0.0  # gaussian form only: exp(-2|pitch rate|) weight (ang_vel weighs the roll one)
    )

    def __post_init__(self):
        if self.form not in REWARD_FORMS:
            raise ValueError(
                f"reward.form {self.form!r} is not allowed; allowed: {', '.join(REWARD_FORMS)}"
            )
        check_ranges(
            self,
            "env.reward.",
            {
                **dict.fromkeys(
                    ("lin_vel", "yaw_rate", "ang_vel", "smoothness", "torque", "pitch_rate"),
                    Range(),
                ),
                "target_vx": POSITIVE,
                "yaw_rate_sigma": POSITIVE,
                "smoothness_scale": POSITIVE,
            },
        )

    @staticmethod
    def presets() -> dict[str, dict]:
        """Named rewards for ``--set env.reward=NAME``."""
        return {
            "default": {},
            # Weights as published in QD_PMTG's control_velocity.py (0.05 r_lv + 0.05 r_av +
            # 0.025 r_s + 0.005 r_br + 0.01 r_bp + 0.0002 r_t).
            "qd_pmtg": {
                "form": "gaussian",
                "lin_vel": 0.05,
                "yaw_rate": 0.05,
                "ang_vel": 0.005,
                "pitch_rate": 0.01,
                "smoothness": 0.025,
                "torque": 0.0002,
            },
        }

    def max_step_reward(self) -> float:
        """The most one control step can earn (tracking at target, no rates, no penalties)."""
        if self.form == "gaussian":
            return self.lin_vel + self.yaw_rate + self.ang_vel + self.pitch_rate
        return self.lin_vel + self.yaw_rate


BACKENDS = ("auto", "mjx", "c")
# Each engine's training solver: the cheapest setting whose episodes stay within the bounds
# of that engine's converged self (30 / 30) on the 63 parity TGs x 320 worlds
# (docs/benchmarks.md, "Episode parity TG by TG"). MuJoCo C reaches its tolerance before
# 10 / 20 in every step measured; at 3 / 6 a gait falls in every world and in none
# converged. MJX passes at 6 / 12 (not at 3 / 6), 1.6x the speed of 10 / 20 on the GPU.
ENGINE_SOLVER = {"c": (10, 20), "mjx": (6, 12)}
MAX_EPISODE_SECONDS = 600.0


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The A1 in PMTG: TG at 60 Hz, IK + PD at 240 Hz."""

    # Keys that earlier versions had, ignored in a saved config.json so that old runs
    # load and resume (an override naming one is still an unknown key). nan_return: a
    # NaN simulation now returns NaN, handled by each consumer (rollout.RolloutResult).
    RETIRED: ClassVar[tuple[str, ...]] = ("nan_return",)

    model_xml: str = "scene.xml"
    # Physics backend (docs/benchmarks.md, "MuJoCo C backend"): "mjx" (batched, jitted; the
    # GPU path), "c" (MuJoCo C through mujoco.rollout, CPU threads) or "auto": c when JAX
    # runs on the CPU (4-7x faster there), mjx otherwise and where only MJX can
    # (episode.resolve_backend). A run saves the engine it resolved to, so a resumed run
    # keeps its physics on any machine. c_threads: C threads, 0 = the machine's cores.
    backend: str = "auto"
    c_threads: int = 0
    # Contact solver (iterations / line-search iterations); 0 = the engine's own,
    # ENGINE_SOLVER, filled in when the engine is known (A1Env, episode.concrete), so a
    # run's config.json records the numbers it trained at (docs/choices.md, "Contact").
    solver_iterations: int = 0
    ls_iterations: int = 0
    # MJX makes 4 contact slots per foot on the heightfield's columns and 1 on the ramp (20
    # slots); > 0 keeps only the deepest N (MJX's max_contact_points), a solver-size lever
    # (docs/benchmarks.md: 8 lets feet sink to the fall-through tolerance; default all).
    max_contact_points: int = 0
    episode_seconds: float = 5.0
    ctrl_dt: float = 1.0 / 60.0
    substeps: int = 4  # physics steps (1/240 s) per control step
    substep_unroll: int = (
        1  # lax.scan unroll of the substeps (a GPU speed lever, docs/benchmarks.md)
    )
    # PD gains of the PyBullet A1 PMTG code (a1_facts.md section 5, QD/OE active set);
    # docs/open_loop_tgs.md compares them with others.
    kp: tuple[float, float, float] = (100.0, 200.0, 200.0)  # abduction, thigh, knee
    kd: tuple[float, float, float] = (1.0, 1.0, 1.0)
    foot_height: float = -0.25  # h of Eq. (1): nominal foot z in the hip frame (m)
    residual_scale: tuple[float, float, float] = (0.03, 0.03, 0.03)  # m per unit action
    freq_scale: float = 0.5  # Hz per unit action (per-leg f_i)
    min_trunk_height: float = 0.12  # m above the terrain (or beam top) under the trunk
    max_tilt: float = 0.8  # rad of roll or pitch
    spawn_clearance: float = 0.003  # m between the lowest foot and the ground at reset
    # Std (m/s) of a random initial base velocity (x, y, z) drawn from the terrain key:
    # 0 in training; the contact-fidelity check (fidelity.py) uses it for varied starts.
    spawn_velocity_noise: float = 0.0
    env_encoding: bool = False  # add one-hot (type, variant) to the observation (Enc.)
    reward: RewardConfig = RewardConfig()

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(
                f"unknown env.backend {self.backend!r}; allowed: {', '.join(BACKENDS)}"
            )
        check_ranges(
            self,
            "env.",
            {
                "c_threads": Range(0, 4096),
                "solver_iterations": Range(0, 1000),
                "ls_iterations": Range(0, 1000),
                "max_contact_points": Range(0, 20),
                "ctrl_dt": Range(0.0, 1.0, lo_open=True),
                "substeps": Range(1, 100),
                "substep_unroll": Range(1, 100),
                "kp": NON_NEGATIVE,
                "kd": NON_NEGATIVE,
                "foot_height": Range(-0.4, 0.0),
                "residual_scale": NON_NEGATIVE,
                "freq_scale": NON_NEGATIVE,
                "min_trunk_height": Range(0.0, 1.0),
                "max_tilt": Range(0.0, math.pi, lo_open=True),
                "spawn_clearance": Range(0.0, 0.1),
                "spawn_velocity_noise": Range(0.0, 1.0),
            },
        )
        if not (
            isinstance(self.episode_seconds, (int, float))
            and not isinstance(self.episode_seconds, bool)
            and self.ctrl_dt <= self.episode_seconds <= MAX_EPISODE_SECONDS
        ):
            raise ValueError(
                f"episode length {self.episode_seconds!r} s (env.episode_seconds, --seconds) "
                f"out of range; allowed: {self.ctrl_dt:.4g}..{MAX_EPISODE_SECONDS:g} s "
                f"(one control step to {MAX_EPISODE_SECONDS / 60:g} minutes)"
            )

    def with_engine_solver(self, backend: str) -> EnvConfig:
        """This config with a solver field left at 0 set to ``backend``'s own
        (ENGINE_SOLVER); set fields are kept."""
        if backend not in ENGINE_SOLVER:
            raise ValueError(f"engine {backend!r}; allowed: {', '.join(ENGINE_SOLVER)}")
        own = ENGINE_SOLVER[backend]
        return dataclasses.replace(
            self,
            solver_iterations=self.solver_iterations or own[0],
            ls_iterations=self.ls_iterations or own[1],
        )

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_seconds / self.ctrl_dt))

    def max_episode_reward(self) -> float:
        """The maximum total reward attainable in one episode (the paper's unit for its
        ablation differences, Sec. IV-C)."""
        return self.reward.max_step_reward() * self.episode_steps


def _build(cls: type[T], values: dict[str, Any], where: str) -> T:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in values.items():
        if k not in fields and k in getattr(cls, "RETIRED", ()):
            continue
        if k not in fields:
            raise KeyError(f"unknown config key {where}{k!r}; allowed: {', '.join(sorted(fields))}")
        default = getattr(cls(), k)
        presets = getattr(type(default), "presets", None)
        if dataclasses.is_dataclass(default) and isinstance(v, str) and presets is not None:
            named = presets()
            if v not in named:
                raise ValueError(
                    f"config key {where}{k}: unknown preset {v!r}; allowed: {', '.join(named)}"
                )
            v = named[v]
        if dataclasses.is_dataclass(default) and not isinstance(default, type):  # a nested config
            if not isinstance(v, dict):
                raise ValueError(f"config key {where}{k} must be a mapping")
            v = _build(type(default), v, f"{where}{k}.")
        elif isinstance(default, tuple):
            if not isinstance(v, (list, tuple)):
                raise ValueError(f"config key {where}{k}={v!r} must be a list like {list(default)}")
            v = tuple(_leaf(default[0], e, f"{where}{k}") for e in v) if default else tuple(v)
        elif default is not None:
            v = _leaf(default, v, f"{where}{k}")
        kwargs[k] = v
    return cls(**kwargs)


def _leaf(default: Any, v: Any, key: str) -> Any:
    """``v`` as the type of ``default`` (bool, int, float or str), or a ValueError naming
    the key, the value and the type: no silent truncation (2.5 is not an int)."""
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise ValueError(f"config key {key} must be true/false, got {v!r}")
        return v
    kind = type(default)
    if kind in (int, float):
        if isinstance(v, str):
            try:
                v = float(v) if kind is float else int(v)
            except ValueError:
                raise ValueError(
                    f"config key {key}={v!r} is not {'an integer' if kind is int else 'a number'}"
                ) from None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(
                f"config key {key}={v!r} is not {'an integer' if kind is int else 'a number'}"
            )
        if kind is int:
            if isinstance(v, float) and not v.is_integer():
                raise ValueError(f"config key {key}={v!r} is not an integer")
            return int(v)
        return float(v)
    if not isinstance(v, kind):
        raise ValueError(f"config key {key}={v!r} must be a {kind.__name__}")
    return v


def from_dict(cls: type[T], values: dict[str, Any]) -> T:
    """Builds a config, raising KeyError for a key that does not exist."""
    return _build(cls, values, "")


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def apply_overrides(cfg: T, overrides: list[str]) -> T:
    """Applies dotted ``key=value`` overrides (values parsed as JSON when they can be)."""
    d = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not KEY=VALUE")
        key, raw = item.split("=", 1)
        try:
            val = json.loads(raw)
        except json.JSONDecodeError:
            val = raw
        node = d
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise KeyError(f"unknown config key {key!r}")
            node = node[p]
        if parts[-1] not in node:
            raise KeyError(
                f"unknown config key {key!r}; allowed at that level: {', '.join(sorted(node))}"
            )
        node[parts[-1]] = val
    return from_dict(type(cfg), d)
