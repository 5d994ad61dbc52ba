"""Configuration: frozen dataclasses grouped by concern, YAML files, typed overrides.

A config is resolved in this order, each layer overriding the previous one:

1. the dataclass defaults below (TD-MPC2's hyperparameters for a 5M model, checked item by
   item in tests/test_world_model.py and tests/test_agent.py);
2. ``config=PATH``: a saved ``config.yaml`` of an earlier run (to reproduce it);
3. ``configs/<algo>.yaml`` for the chosen ``algo=`` (one file per algorithm variant);
4. ``preset=NAME``: ``configs/presets/NAME.yaml`` (e.g. ``cpu``: a tiny model for a CPU);
5. the remaining ``key=value`` overrides, left to right.

A key is ``section.field`` or, where the field name is unique across sections, just
``field`` (``task=``, ``steps=``, ``seeds=``). Values are parsed by the field's declared
type. Every mistake raises :class:`ConfigError` with one line naming the offending key and
the valid choices, before any work is done. Nothing here mutates a config: every change
returns a new frozen object.

Validation is declared, not listed: every numeric field carries its valid range as field
metadata (:func:`_num`, a :class:`Range`) and every choice is a ``Literal``; a section checks
each of its fields when it is built (``__post_init__``), so that no config object with an
out-of-range value can exist, whichever way it was made (a file, an override,
``dataclasses.replace``). What needs several fields at once (``batch_size <= capacity``, the
task exists, ...) is :func:`validate`, which each command calls once before any work
(``train``, ``bench train``, ``config``).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import types
import typing
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, Mapping, Sequence

import yaml


class ConfigError(ValueError):
    """A config key, value, preset or file is invalid. The message is one line."""


# --------------------------------------------------------------------------- ranges

# Counts of steps, rows and updates: the carry's step and update counters are int32, so a job
# must stay below 2**31 of them; 2**30 leaves room for rounding up to whole chunks.
MAX_STEPS = 2**30
# Widths, counts of heads, samples, envs and seeds: far beyond any memory.
MAX_COUNT = 2**16
# Coefficients and scales of losses: larger is no setting anyone means.
MAX_COEF = 1e6


@dataclasses.dataclass(frozen=True)
class Range:
    """The valid values of a numeric config field: ``[low, high]``, an end left out of it with
    ``open_low`` / ``open_high``; ``meanings`` documents values with a special meaning (``{0:
    "only at the end"}``), ``none`` what ``None`` means for an optional field, ``why`` the reason
    for a bound that is not obvious. The error names the field and all of this in one line."""

    low: float
    high: float
    open_low: bool = False
    open_high: bool = False
    meanings: tuple[tuple[float, str], ...] = ()
    none: str | None = None
    why: str | None = None

    def contains(self, value: float) -> bool:
        above = value > self.low if self.open_low else value >= self.low
        below = value < self.high if self.open_high else value <= self.high
        return bool(above and below)  # False for NaN

    def describe(self, integer: bool) -> str:
        left, right = "(" if self.open_low else "[", ")" if self.open_high else "]"
        text = f"{'an integer' if integer else 'a number'} in {left}{_fmt(self.low)}, {_fmt(self.high)}{right}"
        notes = [f"{_fmt(v)}: {m}" for v, m in self.meanings] + ([self.why] if self.why else [])
        if notes:
            text += f" ({'; '.join(notes)})"
        if self.none is not None:
            text += f" or none ({self.none})"
        return text


def _fmt(x: float) -> str:
    if isinstance(x, int) and x > 4096 and x & (x - 1) == 0:
        return f"2**{x.bit_length() - 1}"
    return f"{x:g}"


def _num(default, low, high, *, open_low=False, open_high=False, meanings=None, none=None, why=None):
    """A numeric field with its valid range (see :class:`Range`)."""
    return dataclasses.field(default=default, metadata={"range": Range(
        low, high, open_low, open_high, tuple((meanings or {}).items()), none, why)})


# The section of each section class, for the messages (tests/test_config.py checks it against Config).
_SECTION_NAMES = {"EnvConfig": "env", "ModelConfig": "model", "PlannerConfig": "planner", "ReplayConfig": "replay",
                  "OptimConfig": "optim", "AgentConfig": "agent", "GatingConfig": "gating", "TrainConfig": "train",
                  "LoggingConfig": "logging", "CheckpointConfig": "checkpoint"}


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def field_range(f: dataclasses.Field) -> Range | None:
    """The declared :class:`Range` of a numeric config field (None for other fields)."""
    return f.metadata.get("range")


def _choices(tp: Any) -> tuple | None:
    """The values of a ``Literal`` type (inside an optional), else None."""
    if typing.get_origin(tp) is Literal:
        return typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if typing.get_origin(arg) is Literal:
                return typing.get_args(arg)
    return None


def _choice_text(choices: tuple, optional: bool) -> str:
    names = (["none"] if optional else []) + [str(c) for c in choices]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + f" or {names[-1]}"


def check_field(key: str, value: Any, tp: Any, f: dataclasses.Field) -> None:
    """Refuse ``value`` of field ``key`` (type ``tp``) outside its declared choices or range.

    Raises:
        ConfigError: one line naming ``key``, what is valid and the value.
    """
    optional = typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp)
    if value is None:
        if not optional:
            raise ConfigError(f"{key} must not be none")
        return
    if typing.get_origin(tp) is tuple:
        choices = _choices(typing.get_args(tp)[0])
        if choices is not None and any(v not in choices for v in value):
            raise ConfigError(f"{key} must list names from {_choice_text(choices, False)}, got {list(value)}")
        return
    choices = _choices(tp)
    if choices is not None and value not in choices:
        raise ConfigError(f"{key} must be {_choice_text(choices, optional)}, got '{value}'")
    rng = field_range(f)
    if rng is not None and not rng.contains(value):
        integer = int in (typing.get_args(tp) or (tp,))
        raise ConfigError(f"{key} must be {rng.describe(integer)}, got {value}")


class _Checked:
    """Checks every field of a config section against its declared choices and range when the
    section is built; the one place a single field's value is judged."""

    def __post_init__(self):
        section = _SECTION_NAMES[type(self).__name__]
        for f in dataclasses.fields(self):
            check_field(f"{section}.{f.name}", getattr(self, f.name), _hints(type(self))[f.name], f)


# --------------------------------------------------------------------------- sections


@dataclasses.dataclass(frozen=True)
class EnvConfig(_Checked):
    """Which task and how many vectorized copies of it per seed."""

    task: str = "humanoid-walk"
    num_envs: int = _num(16, 1, MAX_COUNT)
    # None keeps the task's own default (see `gem-mjx tasks`).
    episode_length: int | None = _num(None, 1, MAX_STEPS, none="the task's own")
    action_repeat: int | None = _num(None, 1, 1000, none="the task's own")


@dataclasses.dataclass(frozen=True)
class ModelConfig(_Checked):
    """World-model and policy network sizes (TD-MPC2's 5M model by default)."""

    size: str = "5M"
    latent_dim: int = _num(512, 1, MAX_COUNT)
    enc_dim: int = _num(256, 1, MAX_COUNT)
    num_enc_layers: int = _num(2, 1, 64)
    mlp_dim: int = _num(512, 1, MAX_COUNT)
    num_q: int = _num(5, 2, 64, why="TD targets take the min of 2 heads")
    num_bins: int = _num(101, 2, MAX_COUNT, why="two-hot regression needs 2 bins")
    # The value support in symlog space: symlog(x) = 10 is x = e^10 - 1, about 22,000.
    vmin: float = _num(-10.0, -30.0, 30.0)
    vmax: float = _num(10.0, -30.0, 30.0)
    simnorm_dim: int = _num(8, 1, MAX_COUNT)
    dropout: float = _num(0.01, 0.0, 1.0, open_high=True, meanings={0: "no dropout"})
    # Pre-squash log-std range of the policies. GEM-MPC / PO-MPC / BMPC (the defaults): [-3, 1],
    # BMPC's. These policies model the planner, whose std never falls below planner.min_std =
    # 0.05 = e^-3; a narrower floor (TD-MPC2's -10, configs/tdmpc2.yaml) lets the forward KL from
    # a plan at an action bound to pi_reg grow without limit (the h1hand-stand divergence).
    log_std_min: float = _num(-3.0, -20.0, 20.0)
    log_std_max: float = _num(1.0, -20.0, 20.0)
    # pi_s's own floor in place of log_std_min (None: the shared one). pi_s is the one policy
    # not distilled from the plans, so its width can be set apart from pi_reg's and pi_bc's.
    pi_s_log_std_min: float | None = _num(None, -20.0, 20.0, none="model.log_std_min")
    # "bfloat16": matmuls in bf16 (float32 parameters and accumulation, float32 everywhere else).
    # Not the default: bf16 Q values flip 16% of the bc gate's and 9% of the reg gate's
    # decisions (benchmarks/gate_precision.py), and the reg gate's temperature on h1hand is
    # 1/61 of a reward unit. The plan alone is in bf16 (planner.plan_matmul_dtype).
    matmul_dtype: Literal["float32", "bfloat16"] = "float32"
    # TD-MPC2's termination head: predicts from each latent whether the episode terminated on
    # reaching it (binary cross-entropy on `terminated`, optim.termination_coef), and planning
    # stops rewards and the bootstrap after the first predicted termination (> 0.5). None: on
    # for tasks that can terminate (HumanoidBench), off for those that cannot (DMC).
    termination: bool | None = None


@dataclasses.dataclass(frozen=True)
class PlannerConfig(_Checked):
    """MPPI in latent space."""

    horizon: int = _num(3, 1, 256)
    num_samples: int = _num(512, 1, MAX_COUNT)
    iterations: int = _num(6, 1, 1024)
    # Added to `iterations` when the action has at least 20 dimensions (TD-MPC2).
    extra_iterations_large_action: int = _num(2, 0, 1024)
    num_elites: int = _num(64, 1, MAX_COUNT)
    num_pi_trajs: int = _num(24, 0, MAX_COUNT, meanings={0: "no policy trajectories, MPPI samples alone"})
    min_std: float = _num(0.05, 0.0, 100.0, open_low=True)
    max_std: float = _num(2.0, 0.0, 100.0, open_low=True)
    temperature: float = _num(0.5, 0.0, MAX_COEF, open_low=True)
    # Unroll the MPPI iteration loop instead of a lax.scan (the horizon loop is always unrolled).
    unroll_iterations: bool = False
    # Matmul dtype of the world model while planning (acting and reanalyze); none: model.matmul_dtype.
    # bf16 plans while every loss and gate stays in the model's dtype: on an H200 10-15% less
    # wall time at 3-8 seeds with the gate rates of float32 (PERFORMANCE.md, Learning checks).
    # The CPU presets plan in float32: bf16 matmuls are slower on a CPU.
    plan_matmul_dtype: Literal["float32", "bfloat16"] | None = "bfloat16"


@dataclasses.dataclass(frozen=True)
class ReplayConfig(_Checked):
    """On-device ring buffer, per seed."""

    capacity: int = _num(1_000_000, 1, MAX_STEPS)
    batch_size: int = _num(256, 1, MAX_COUNT)


@dataclasses.dataclass(frozen=True)
class OptimConfig(_Checked):
    """Losses and optimizer."""

    lr: float = _num(3e-4, 0.0, 1.0, open_low=True)
    enc_lr_scale: float = _num(0.3, 0.0, 1000.0, meanings={0: "the encoder is not trained"})
    grad_clip_norm: float = _num(20.0, 0.0, MAX_COEF, open_low=True)
    policy_adam_eps: float = _num(1e-5, 0.0, 1.0, open_low=True)
    tau: float = _num(0.01, 0.0, 1.0, open_low=True, meanings={1: "targets copy the online networks"})
    rho: float = _num(0.5, 0.0, 1.0, open_low=True)
    consistency_coef: float = _num(20.0, 0.0, MAX_COEF)
    reward_coef: float = _num(0.1, 0.0, MAX_COEF)
    value_coef: float = _num(0.1, 0.0, MAX_COEF)
    termination_coef: float = _num(1.0, 0.0, MAX_COEF)
    entropy_coef: float = _num(1e-4, 0.0, MAX_COEF)
    # TD-MPC2's entropy term with the tanh Jacobian: the policy's log-probability of its squashed
    # sample, ``A * log N(u) - sum_d log(1 - tanh(u_d)^2)`` (HumanoidBench's TD-MPC2, the source of
    # the published TD-MPC2 curves, and tdmpc2-jax). False: ``A * log N(u)`` alone, as current
    # official TD-MPC2 (its entropy scale cancels the Jacobian). The default keeps what configs
    # written before this field ran; configs/tdmpc2.yaml sets it.
    entropy_tanh_jacobian: bool = False
    # The discount gamma. None: TD-MPC2's episode-length heuristic clip((L/5 - 1) / (L/5),
    # discount_min, discount_max), 0.995 on HumanoidBench (HumanoidBench's TD-MPC2 uses it); a
    # number fixes it (0.99 in the JAX stack the paper ran: bmpc-jax and the PO-MPC author's
    # tdmpc2-jax fork). Each variant's YAML says which it follows.
    discount: float | None = _num(None, 0.0, 1.0, open_low=True, open_high=True,
                                  none="TD-MPC2's episode-length heuristic")
    discount_min: float = _num(0.95, 0.0, 1.0, open_low=True, open_high=True)
    discount_max: float = _num(0.995, 0.0, 1.0, open_low=True, open_high=True)
    # true: the TD targets bootstrap through a termination (a fall), as HumanoidBench's TD-MPC2 and
    # bmpc-jax (without its continue head) do: they end the episode there but never cut the
    # target. false: ``r + gamma (1 - terminated) V'``, sound RL (the tdmpc2-jax fork's td_target).
    # Truncation never cuts a target either way.
    bootstrap_terminations: bool = False


@dataclasses.dataclass(frozen=True)
class AgentConfig(_Checked):
    """What an algorithm variant is made of; each ``configs/<algo>.yaml`` sets these.

    The defaults are GEM-MPC's (the default algorithm). Policy networks follow from the
    fields: ``pi_s`` when "s" plans, ``pi_reg`` when pi_s is KL-regularized, ``pi_bc`` when
    "bc" plans; each planning policy has its own Q ensemble (``Q_s``, ``Q_bc``).
    """

    # Sampling policies that plan, one MPPI branch and one Q ensemble each: "s" (pi_s) and/or
    # "bc" (pi_bc). Both: decentralized two-branch MPPI scored with eq:alg_evaluation.
    sampling_policies: tuple[Literal["s", "bc"], ...] = ("s", "bc")
    # pi_s objective: "kl_regularized" (eq:pompc_policy_update with pi_reg, Q_s on the soft
    # target eq:pompc_regQ_update) or "max_entropy" (TD-MPC2's, only with sampling_policies=[s]).
    pi_s_objective: Literal["kl_regularized", "max_entropy"] = "kl_regularized"
    # lambda of eq:pompc_policy_update, eq:pompc_regQ_update and eq:reg_gating, in reward units:
    # pi_s maximizes (Q - w * KL(pi_s || pi_reg)) / scale, the soft target subtracts w times the
    # log-ratio, and the reg gate's temperature is w, with w = variant.kl_weight(cfg, A): kl_coef for
    # kl_reduction "sum" (the KL of the whole policy), kl_coef / A for "mean". Fixed in reward
    # units so that no running scale of Q feeds back into Q's own target.
    kl_coef: float = _num(1.0, 0.0, MAX_COEF)
    # How lambda (kl_coef) meets the KL of the action's dimensions: "sum", lambda times the KL of
    # the whole policy (the paper's J(pi), soft Bellman target and reg gate: the KL summed over
    # the dimensions); "mean", lambda times the mean over the dimensions, i.e. the paper's lambda
    # divided by A (1/61 on h1hand). The default keeps what configs written before this field
    # ran; every KL-regularized variant's YAML sets it.
    kl_reduction: Literal["sum", "mean"] = "mean"
    # Divergence pi_bc minimizes to the stored plans: "reverse" KL(pi_bc || pi_P) (eq:rkl_loss;
    # BMPC's direction too) or "forward" KL(pi_P || pi_bc).
    bc_divergence: Literal["reverse", "forward"] = "reverse"
    # Weights of the distillation losses (pi_reg's forward KL, pi_bc's KL) next to pi_s's objective.
    reg_coef: float = _num(1.0, 0.0, MAX_COEF)
    bc_coef: float = _num(1.0, 0.0, MAX_COEF)
    # Entropy bonus of pi_bc, times TD-MPC2's scaled entropy (BMPC: 1e-4; GEM: none).
    bc_entropy_coef: float = _num(0.0, 0.0, MAX_COEF)
    # Divide pi_bc's KL to the plans by its running 5-95 percentile range (BMPC's policy loss).
    bc_kl_scale: bool = False
    # Decentralized MPPI, per branch: policy trajectories (n_bias) and elites; each branch gets
    # planner.num_samples / 2 candidates (TD-MPC2's 24 and 64 split over two branches).
    branch_pi_trajs: int = _num(12, 0, MAX_COUNT, meanings={0: "no policy trajectories in a branch"})
    branch_elites: int = _num(32, 1, MAX_COUNT)
    # The stored planning target's first-action mean: "mean", the selected branch's MPPI mean
    # (the paper's a_P), or "elite", the elite that the executed action was drawn around (BMPC).
    # Its std is the MPPI std either way.
    plan_target: Literal["mean", "elite"] = "mean"
    # Lazy reanalyze (BMPC): every reanalyze_interval updates (0: never) re-plan the first
    # reanalyze_batch sampled sub-trajectories at each of their H states and write the new
    # first-action (mean, std) back into the replay buffer.
    reanalyze_interval: int = _num(0, 0, MAX_STEPS, meanings={0: "never"})
    reanalyze_batch: int = _num(20, 1, MAX_COUNT)
    # The policies' log-std range while they propose trajectories for reanalyze (BMPC explores
    # wider there: [-2, 1] against its acting range [-3, 1]); none: their own model range.
    reanalyze_log_std_min: float | None = _num(None, -20.0, 20.0, none="model.log_std_min")
    reanalyze_log_std_max: float | None = _num(None, -20.0, 20.0, none="model.log_std_max")


@dataclasses.dataclass(frozen=True)
class GatingConfig(_Checked):
    """Gated Planning Distillation (GEM-MPC, eq:bc_gating and eq:reg_gating)."""

    # false: every stored plan is distilled (the gate rate is 1).
    gate_bc: bool = True
    gate_reg: bool = True
    # Monte Carlo samples of pi_bc (pi_reg) on the left-hand side of the bc (reg) gate.
    n_bc: int = _num(16, 1, MAX_COUNT)
    n_reg: int = _num(16, 1, MAX_COUNT)
    # lambda of eq:bc_gating on raw Q; none: 1 / planner.temperature (the MPPI temperature,
    # which multiplies values), i.e. 2. The reg gate's lambda is agent.kl_coef.
    bc_lambda: float | None = _num(None, 0.0, MAX_COEF, open_low=True, none="1 / planner.temperature")
    # true: the gates' Q computes each latent's part of the first layer once for its 1 + N
    # actions (21% fewer update FLOPs for gem at 5M; 5.4% less time per env step on h1hand-walk
    # on an H100, PERFORMANCE.md). Equal to the plain Q up to float rounding: in float32 both
    # gates took the same decisions on 5,063 replayed targets of a trained tiny agent
    # (benchmarks/gate_precision.py), and twice 8 seeds of the tiny CPU cartpole-balance
    # check learned as well as without it.
    shared_latent_q: bool = True


@dataclasses.dataclass(frozen=True)
class TrainConfig(_Checked):
    """The training job."""

    # A configs/<algo>.yaml (see `gem-mjx algos`); its agent section defines the variant.
    algo: str = "gem"
    # Agent steps per seed, summed over that seed's envs (the unit of published curves); rounded
    # up to whole chunks of logging.log_every.
    steps: int = _num(1_000_000, 1, MAX_STEPS)
    seed: int = _num(0, 0, MAX_STEPS)
    # Seeds trained together (vmapped); seed i is the run with seed `seed + i`.
    seeds: int = _num(1, 1, MAX_COUNT)
    # Local devices the seed axis is split over (seeds must be a multiple); none: all of them.
    devices: int | None = _num(None, 1, MAX_COUNT, none="all local devices")
    # Gradient updates per agent step: a scan step does num_envs * utd updates.
    utd: float = _num(1.0, 0.0, 1024.0, open_low=True)
    # Random-action steps before learning. None: the task suite's own, 1e4 on HumanoidBench (the
    # paper), max(1000, 5 * episode_length) on DMC (TD-MPC2).
    seed_steps: int | None = _num(None, 1, MAX_STEPS, none="the task suite's own")
    # Whether the pretraining updates at the end of the seed phase also train the policies.
    # The paper (and BMPC) pretrain the world model and the Q functions only: seed-phase rows
    # carry no plan to distill. TD-MPC2 updates everything, its policy included.
    pretrain_policies: bool = False
    # Env steps per seed between evaluations; the last chunk always evaluates.
    eval_every: int = _num(10_000, 0, MAX_STEPS, meanings={0: "evaluate only at the end"})
    eval_episodes: int = _num(10, 1, MAX_COUNT)


@dataclasses.dataclass(frozen=True)
class LoggingConfig(_Checked):
    """Where results go and how often."""

    run_dir: str | None = None
    # Env steps per seed per chunk (one log point each): log_every // num_envs scan steps, at least 1.
    log_every: int = _num(1_000, 1, MAX_STEPS)
    progress: bool = True
    # At every evaluation, one episode of the first seed as a Rerun recording in
    # RUN_DIR/recordings (an .npz where rerun-sdk is missing: see gem-mjx record --from-npz).
    record: bool = False


@dataclasses.dataclass(frozen=True)
class CheckpointConfig(_Checked):
    """Orbax checkpoints of the whole train carry (see gem_mjx/host/checkpoint.py)."""

    # Env steps per seed between checkpoints (0: only at the end and when stopped).
    checkpoint_every: int = _num(100_000, 0, MAX_STEPS, meanings={0: "only at the end and when stopped"})
    # Checkpoints kept (the oldest are deleted).
    keep: int = _num(3, 1, 10_000)
    # Include the replay buffer: needed for an exact resume, and usually the largest part.
    save_replay: bool = True


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole resolved configuration of one run."""

    env: EnvConfig = EnvConfig()
    model: ModelConfig = ModelConfig()
    planner: PlannerConfig = PlannerConfig()
    replay: ReplayConfig = ReplayConfig()
    optim: OptimConfig = OptimConfig()
    agent: AgentConfig = AgentConfig()
    gating: GatingConfig = GatingConfig()
    train: TrainConfig = TrainConfig()
    logging: LoggingConfig = LoggingConfig()
    checkpoint: CheckpointConfig = CheckpointConfig()
    # Name of the preset that was applied, kept so that config.yaml says how it was made.
    preset: str | None = None


SECTIONS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Config) if f.name != "preset")
_SPECIAL_KEYS = ("algo", "preset", "config")

# Installed from a wheel, configs/ ships as gem_mjx/configs; in a source checkout (and an
# editable install) it is the repo's top-level configs/.
_INSTALLED_CONFIG_DIR = Path(__file__).resolve().parent / "configs"
_SOURCE_CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


# --------------------------------------------------------------------------- files


def config_dir() -> Path:
    """The folder of YAML configs: ``gem_mjx/configs`` when installed, else the repo's ``configs/``."""
    if _INSTALLED_CONFIG_DIR.is_dir():
        return _INSTALLED_CONFIG_DIR
    if (_SOURCE_CONFIG_DIR / "presets").is_dir():
        return _SOURCE_CONFIG_DIR
    raise ConfigError(f"gem-mjx configs not found in {_INSTALLED_CONFIG_DIR} or {_SOURCE_CONFIG_DIR}: reinstall gem-mjx")


def preset_names() -> list[str]:
    """Names accepted by ``preset=``."""
    return sorted(p.stem for p in (config_dir() / "presets").glob("*.yaml"))


def model_size_names() -> list[str]:
    """Names accepted by ``size=`` (``configs/models/<size>.yaml``)."""
    return sorted(p.stem for p in (config_dir() / "models").glob("*.yaml"))


def algo_config_names() -> list[str]:
    """Algorithm variants that have a ``configs/<algo>.yaml``."""
    return sorted(p.stem for p in config_dir().glob("*.yaml"))


def check_algo_available(cfg: Config) -> Config:
    """Refuse a ``train.algo`` without a ``configs/<algo>.yaml`` (the one check of whether a
    variant exists: ``algo=``, a saved or hand-written config, ``bench train``); return ``cfg``."""
    available = algo_config_names()
    if cfg.train.algo not in available:
        raise ConfigError(f"unknown algo '{cfg.train.algo}'; valid algos: {', '.join(available)}")
    return cfg


def algo_description(name: str) -> str:
    """The first comment line of ``configs/<name>.yaml`` (its one-line description)."""
    for line in (config_dir() / f"{name}.yaml").read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def config_files() -> list[Path]:
    """Every YAML file shipped in ``configs/``."""
    return sorted(config_dir().rglob("*.yaml"))


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {path} is not valid YAML: {str(err).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of sections, got {type(data).__name__}")
    return data


# --------------------------------------------------------------------------- typing


def _field_types(section_cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(section_cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(section_cls)}


def _section_classes() -> dict[str, type]:
    hints = typing.get_type_hints(Config)
    return {name: hints[name] for name in SECTIONS}


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + " or none"
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if origin is Literal:
        return _choice_text(typing.get_args(tp), False)
    return getattr(tp, "__name__", str(tp))


_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}


def parse_value(key: str, raw: Any, tp: Any) -> Any:
    """Convert ``raw`` (a command-line string or a YAML value) to type ``tp``.

    Raises:
        ConfigError: naming ``key``, the value and the expected type.
    """
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _parse_union(key, raw, tp)
    if origin is Literal:  # a string here; check_field judges the choice, naming them all
        return parse_value(key, raw, str)
    if origin is tuple:
        return _parse_tuple(key, raw, tp)
    parse = _SCALAR_PARSERS.get(tp)
    if parse is None:
        raise TypeError(f"config field {key} has unsupported type {tp}")
    return parse(key, raw)


def _parse_union(key: str, raw: Any, tp: Any) -> Any:
    """None where ``tp`` allows it and ``raw`` says none, else the first member type that parses."""
    args = typing.get_args(tp)
    if raw is None or (isinstance(raw, str) and raw.strip().lower() in ("none", "null", "~")):
        if type(None) in args:
            return None
    inner = [a for a in args if a is not type(None)]
    for candidate in inner:
        try:
            return parse_value(key, raw, candidate)
        except ConfigError:
            continue
    raise ConfigError(f"bad value for {key}: {raw!r} is not {_type_name(tp)}")


def _parse_tuple(key: str, raw: Any, tp: Any) -> tuple:
    """A list (YAML) or a comma-separated string, brackets optional, of ``tp``'s element type."""
    (elem,) = typing.get_args(tp)[:1]
    if isinstance(raw, str):
        text = raw.strip().strip("[]()")
        items = [t.strip() for t in text.split(",") if t.strip()]
    elif isinstance(raw, (list, tuple)):
        items = list(raw)
    else:
        raise ConfigError(f"bad value for {key}: {raw!r} is not {_type_name(tp)}")
    return tuple(parse_value(key, item, elem) for item in items)


def _parse_bool(key: str, raw: Any) -> bool:
    if isinstance(raw, bool):
        return raw
    if isinstance(raw, str) and raw.strip().lower() in _TRUE | _FALSE:
        return raw.strip().lower() in _TRUE
    raise ConfigError(f"bad value for {key}: {raw!r} is not a bool (true or false)")


def _parse_int(key: str, raw: Any) -> int:
    """An int, or a float or string (``1e6``, ``1_000``) that is a whole number; never a bool."""
    if isinstance(raw, bool):
        raise ConfigError(f"bad value for {key}: {raw!r} is not an int")
    if isinstance(raw, int):
        return raw
    try:
        number = float(str(raw).replace("_", "")) if not isinstance(raw, float) else raw
    except ValueError:
        raise ConfigError(f"bad value for {key}: {raw!r} is not an int") from None
    if not float(number).is_integer():
        raise ConfigError(f"bad value for {key}: {raw!r} is not an int")
    return int(number)


def _parse_float(key: str, raw: Any) -> float:
    if isinstance(raw, bool):
        raise ConfigError(f"bad value for {key}: {raw!r} is not a float")
    try:
        return float(str(raw).replace("_", "")) if not isinstance(raw, (int, float)) else float(raw)
    except ValueError:
        raise ConfigError(f"bad value for {key}: {raw!r} is not a float") from None


def _parse_str(key: str, raw: Any) -> str:
    if isinstance(raw, (dict, list, bool)) or raw is None:
        raise ConfigError(f"bad value for {key}: {raw!r} is not a string")
    return str(raw)


_SCALAR_PARSERS: dict[Any, Callable[[str, Any], Any]] = {
    bool: _parse_bool, int: _parse_int, float: _parse_float, str: _parse_str,
}


# --------------------------------------------------------------------------- keys


def valid_keys() -> list[str]:
    """Every ``section.field`` key, in declaration order."""
    return [f"{s}.{f}" for s, cls in _section_classes().items() for f in _field_types(cls)]


def _short_key_index() -> dict[str, list[str]]:
    index: dict[str, list[str]] = {}
    for full in valid_keys():
        index.setdefault(full.split(".", 1)[1], []).append(full)
    return index


def resolve_key(key: str) -> tuple[str, str]:
    """Map ``field`` or ``section.field`` to ``(section, field)``.

    Raises:
        ConfigError: for unknown or ambiguous keys, listing the valid ones.
    """
    if "." in key:
        section, name = key.split(".", 1)
        classes = _section_classes()
        if section not in classes:
            raise ConfigError(f"unknown config section '{section}' in '{key}'; valid sections: {', '.join(classes)}")
        fields = _field_types(classes[section])
        if name not in fields:
            raise ConfigError(
                f"unknown config key '{key}'{_did_you_mean(key)}; valid keys of {section}: "
                + ", ".join(f"{section}.{f}" for f in fields)
            )
        return section, name
    matches = _short_key_index().get(key, [])
    if len(matches) == 1:
        return tuple(matches[0].split(".", 1))  # type: ignore[return-value]
    if len(matches) > 1:
        raise ConfigError(f"ambiguous config key '{key}': use one of {', '.join(matches)}")
    raise ConfigError(
        f"unknown config key '{key}'{_did_you_mean(key)}; valid keys: {', '.join(valid_keys())}"
    )


def _did_you_mean(key: str) -> str:
    candidates = valid_keys() + list(_short_key_index())
    close = difflib.get_close_matches(key, candidates, n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(close)}?)" if close else ""


# --------------------------------------------------------------------------- building


def _apply(cfg: Config, section: str, name: str, raw: Any, source: str) -> Config:
    cls = _section_classes()[section]
    tp = _field_types(cls)[name]
    label = f"{section}.{name}" + (f" in {source}" if source else "")
    value = parse_value(label, raw, tp)
    check_field(label, value, tp, {f.name: f for f in dataclasses.fields(cls)}[name])
    new_section = dataclasses.replace(getattr(cfg, section), **{name: value})
    return dataclasses.replace(cfg, **{section: new_section})


def apply_mapping(cfg: Config, data: Mapping[str, Any], source: str = "") -> Config:
    """Apply a nested ``{section: {field: value}}`` mapping (a YAML file's content)."""
    for section, values in data.items():
        if section == "preset":
            cfg = dataclasses.replace(cfg, preset=None if values is None else str(values))
            continue
        if section not in SECTIONS:
            where = f" in {source}" if source else ""
            raise ConfigError(
                f"unknown config section '{section}'{where}; valid sections: {', '.join(SECTIONS)}, preset"
            )
        if not isinstance(values, Mapping):
            raise ConfigError(f"config section '{section}' in {source or 'mapping'} must be a mapping of keys")
        for name, raw in values.items():
            fields = _field_types(_section_classes()[section])
            if name not in fields:
                raise ConfigError(
                    f"unknown config key '{section}.{name}'" + (f" in {source}" if source else "")
                    + f"; valid keys of {section}: " + ", ".join(f"{section}.{f}" for f in fields)
                )
            cfg = _apply(cfg, section, name, raw, source)
    return cfg


def parse_overrides(tokens: Iterable[str]) -> list[tuple[str, str]]:
    """Split ``key=value`` tokens. A token without ``=`` is an error."""
    pairs = []
    for token in tokens:
        key, sep, value = token.partition("=")
        if not sep or not key:
            raise ConfigError(f"bad argument '{token}': expected key=value (e.g. task=humanoid-walk steps=100000)")
        pairs.append((key.strip(), value))
    return pairs


def load(overrides: Sequence[str] | Mapping[str, Any] = (), base: Config | None = None) -> Config:
    """Resolve a config from defaults, files and ``key=value`` overrides.

    Args:
        overrides: command-line tokens ``["task=cartpole-swingup", "model.latent_dim=64"]``
            or a mapping ``{"task": "cartpole-swingup"}``. ``config=PATH``, ``algo=NAME`` and
            ``preset=NAME`` are applied first, in that order, wherever they stand; ``size=NAME``
            (``model.size``) applies ``configs/models/NAME.yaml`` where it stands.
        base: start from this config instead of the defaults.

    Returns:
        A new frozen :class:`Config`; ``base`` and the files are not modified.

    Raises:
        ConfigError: unknown key, bad value, unknown preset or unreadable file.
    """
    if isinstance(overrides, Mapping):
        pairs = [(str(k), v) for k, v in overrides.items()]
    else:
        pairs = parse_overrides(overrides)
    special = {k: v for k, v in pairs if k in _SPECIAL_KEYS}
    rest = [(k, v) for k, v in pairs if k not in _SPECIAL_KEYS]

    cfg = base if base is not None else Config()
    if "config" in special:
        cfg = apply_mapping(Config(), _read_yaml(Path(special["config"])), source=str(special["config"]))
    if "algo" in special:
        cfg = check_algo_available(_apply(cfg, "train", "algo", special["algo"], ""))
    # A saved config is already resolved: its algo file is re-applied only if algo= is given.
    algo_file = config_dir() / f"{cfg.train.algo}.yaml"
    if ("algo" in special or "config" not in special) and algo_file.is_file():
        cfg = apply_mapping(cfg, _read_yaml(algo_file), source=f"configs/{algo_file.name}")
    if "preset" in special and special["preset"] not in (None, "", "none"):
        name = str(special["preset"])
        path = config_dir() / "presets" / f"{name}.yaml"
        if not path.is_file():
            raise ConfigError(f"unknown preset '{name}'; valid presets: {', '.join(preset_names())}")
        cfg = apply_mapping(cfg, _read_yaml(path), source=f"configs/presets/{name}.yaml")
        cfg = dataclasses.replace(cfg, preset=name)
    for key, raw in rest:
        section, name = resolve_key(key)
        if (section, name) == ("model", "size"):
            cfg = _apply_model_size(cfg, str(raw))
        cfg = _apply(cfg, section, name, raw, "")
    return cfg


def _apply_model_size(cfg: Config, size: str) -> Config:
    path = config_dir() / "models" / f"{size}.yaml"
    if not path.is_file():
        raise ConfigError(f"unknown model size '{size}'; valid sizes: {', '.join(model_size_names())}")
    return apply_mapping(cfg, _read_yaml(path), source=f"configs/models/{size}.yaml")


def to_dict(cfg: Config) -> dict[str, Any]:
    """A plain nested dict (lists for tuples), as written to ``config.yaml``."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    out: dict[str, Any] = {}
    for section in SECTIONS:
        out[section] = {k: plain(v) for k, v in dataclasses.asdict(getattr(cfg, section)).items()}
    out["preset"] = cfg.preset
    return out


def save(cfg: Config, path: str | Path) -> Path:
    """Write the fully resolved config as YAML (atomically: temp file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    tmp.replace(path)
    return path


def load_file(path: str | Path) -> Config:
    """Load a saved ``config.yaml`` (strictly: unknown keys are errors)."""
    return apply_mapping(Config(), _read_yaml(Path(path)), source=str(path))


# --------------------------------------------------------------------------- checks


def validate(cfg: Config) -> Config:
    """Check what needs several fields at once (each field's own range and choices are checked
    when its section is built); return ``cfg`` unchanged. Each command calls it once, before
    any work.

    Raises:
        ConfigError: naming the first offending key and what is valid.
    """
    import envs  # local: keeps `import gem_mjx.config` light

    if cfg.env.task not in envs.names():
        raise ConfigError(f"unknown task '{cfg.env.task}'; valid tasks: {', '.join(envs.names())}")
    check_algo_available(cfg)
    if cfg.replay.batch_size > cfg.replay.capacity:
        raise ConfigError(f"replay.batch_size ({cfg.replay.batch_size}) must not exceed replay.capacity"
                          f" ({cfg.replay.capacity})")
    if not float(cfg.env.num_envs * cfg.train.utd).is_integer():
        raise ConfigError(
            f"train.utd must make num_envs * utd an integer, got utd={cfg.train.utd}"
            f" with num_envs={cfg.env.num_envs}"
        )
    if (cfg.train.steps + cfg.logging.log_every) * cfg.train.utd >= 2**31:
        raise ConfigError(f"train.steps * train.utd ({cfg.train.steps} * {cfg.train.utd:g}) must stay below 2**31"
                          " updates (the carry counts them in int32)")
    if cfg.model.latent_dim % cfg.model.simnorm_dim:
        raise ConfigError(
            f"model.latent_dim ({cfg.model.latent_dim}) must be a multiple of model.simnorm_dim"
            f" ({cfg.model.simnorm_dim})"
        )
    if not cfg.model.vmin < cfg.model.vmax:
        raise ConfigError(f"model.vmin ({cfg.model.vmin}) must be below model.vmax ({cfg.model.vmax})")
    if not cfg.planner.num_elites <= cfg.planner.num_samples:
        raise ConfigError(
            f"planner.num_elites ({cfg.planner.num_elites}) must not exceed planner.num_samples"
            f" ({cfg.planner.num_samples})"
        )
    if cfg.replay.capacity // cfg.env.num_envs < cfg.planner.horizon + 2:
        raise ConfigError(
            f"replay.capacity ({cfg.replay.capacity}) must give each of the {cfg.env.num_envs} envs at least"
            f" horizon + 2 = {cfg.planner.horizon + 2} rows"
        )
    if not cfg.optim.discount_min <= cfg.optim.discount_max:
        raise ConfigError("optim.discount_min and optim.discount_max must satisfy 0 < min <= max < 1, got"
                          f" {cfg.optim.discount_min} and {cfg.optim.discount_max}")
    if not cfg.planner.min_std <= cfg.planner.max_std:
        raise ConfigError(
            f"planner.min_std and planner.max_std must satisfy 0 < min_std <= max_std, got"
            f" {cfg.planner.min_std} and {cfg.planner.max_std}"
        )
    _validate_agent(cfg)
    return cfg


SAMPLING_POLICIES = typing.get_args(typing.get_args(_hints(AgentConfig)["sampling_policies"])[0])


def _validate_agent(cfg: Config) -> None:
    a, p = cfg.agent, cfg.planner
    policies = a.sampling_policies
    if not policies or len(set(policies)) != len(policies):
        raise ConfigError(
            f"agent.sampling_policies must be a non-empty list of distinct names from {', '.join(SAMPLING_POLICIES)},"
            f" got {list(policies)}"
        )
    if list(policies) != [x for x in SAMPLING_POLICIES if x in policies]:
        raise ConfigError(f"agent.sampling_policies must list s before bc, got {list(policies)}")
    if a.pi_s_objective == "max_entropy" and policies != ("s",):
        raise ConfigError(f"agent.pi_s_objective=max_entropy (TD-MPC2) needs sampling_policies=[s], got {list(policies)}")
    if a.pi_s_objective == "kl_regularized" and "s" in policies and a.kl_coef <= 0:
        raise ConfigError(f"agent.kl_coef must be positive for a KL-regularized pi_s, got {a.kl_coef}")
    if len(policies) == 2:
        half = p.num_samples // 2
        if not 0 <= a.branch_pi_trajs < half or not 0 < a.branch_elites <= half:
            raise ConfigError(
                f"each MPPI branch gets planner.num_samples / 2 = {half} candidates: agent.branch_pi_trajs must be in"
                f" [0, {half}) and agent.branch_elites in [1, {half}], got {a.branch_pi_trajs} and {a.branch_elites}"
            )
    elif not 0 <= p.num_pi_trajs < p.num_samples:
        raise ConfigError(
            f"planner.num_pi_trajs must be in [0, num_samples={p.num_samples}), got {p.num_pi_trajs}"
        )
    if a.reanalyze_interval > 0 and not 0 < a.reanalyze_batch <= cfg.replay.batch_size:
        raise ConfigError(
            f"agent.reanalyze_batch must be in [1, replay.batch_size={cfg.replay.batch_size}], got {a.reanalyze_batch}"
        )
    low = cfg.model.log_std_min if a.reanalyze_log_std_min is None else a.reanalyze_log_std_min
    high = cfg.model.log_std_max if a.reanalyze_log_std_max is None else a.reanalyze_log_std_max
    if not cfg.model.log_std_min < cfg.model.log_std_max or not low < high:
        raise ConfigError(
            "the policies' log-std range must satisfy min < max: model.log_std_min/max are"
            f" {cfg.model.log_std_min}/{cfg.model.log_std_max}, agent.reanalyze_log_std_min/max {low}/{high}"
        )
    pi_s_low = cfg.model.pi_s_log_std_min
    if pi_s_low is not None and not pi_s_low < cfg.model.log_std_max:
        raise ConfigError(
            f"model.pi_s_log_std_min must be below model.log_std_max={cfg.model.log_std_max} (or none), got {pi_s_low}"
        )


def discount_for(cfg: Config, episode_length: int) -> float:
    """gamma of ``cfg`` on a task of ``episode_length`` agent steps: ``optim.discount`` where
    set, else TD-MPC2's heuristic between ``optim.discount_min`` and ``optim.discount_max``."""
    from gem_mjx import math as gm  # local: keeps `import gem_mjx.config` free of JAX

    if cfg.optim.discount is not None:
        return float(cfg.optim.discount)
    return gm.discount_from_episode_length(episode_length, cfg.optim.discount_min, cfg.optim.discount_max)

