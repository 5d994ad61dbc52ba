"""Steady-state throughput measurements (``gem-mjx bench env|train|hardware``).

``bench env``: the environments alone; ``bench train``: the compiled training chunk, and with
``stages`` its planning, physics and update stages alone with their FLOPs; ``bench
hardware``: matmul rates and kernel launch cost of the device. Every figure is taken after
compilation and one warm-up call, with ``block_until_ready``, over a jitted ``lax.scan`` of
``steps`` agent steps (random actions, auto-reset on). Peak memory comes from
:mod:`gem_mjx.host.resources`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import statistics
import time
import typing
from typing import Any

import jax
import jax.numpy as jnp

import envs
from gem_mjx.config import ConfigError, parse_value


@dataclasses.dataclass(frozen=True)
class EnvBenchResult:
    task: str
    num_envs: int
    steps: int
    repeats: int
    device: str
    compile_s: float
    step_ms: float  # wall time of one batched agent step (all envs)
    env_steps_per_s: float  # agent steps per second, summed over envs
    physics_steps_per_s: float  # physics substeps per second, summed over envs
    physics_steps_per_step: int
    finite: bool
    autoreset: bool = True

    def markdown_row(self) -> str:
        return (
            f"| {self.device} | {self.task} | {self.num_envs} | {'on' if self.autoreset else 'off'} |"
            f" {self.compile_s:.1f} | {self.step_ms:.2f} |"
            f" {self.env_steps_per_s:,.0f} | {self.physics_steps_per_s:,.0f} |"
        )


def device_name() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)}"


def parse_task_overrides(task: str, raw: dict[str, str]) -> dict[str, Any]:
    """Type ``raw`` string overrides by the task config's field types."""
    try:
        defaults = envs.task_config(task)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    hints = typing.get_type_hints(type(defaults))
    valid = [f.name for f in dataclasses.fields(defaults)]
    out = {}
    for key, value in raw.items():
        if key not in valid:
            raise ConfigError(f"unknown override '{key}' for task '{task}'; valid overrides: {', '.join(valid)}")
        out[key] = parse_value(key, value, hints[key])
    return out


def bench_env(task: str, num_envs: int, steps: int = 100, repeats: int = 5, seed: int = 0,
              autoreset: bool = True, **task_overrides) -> EnvBenchResult:
    """Time ``steps`` batched agent steps of ``task`` over ``num_envs`` envs.

    ``autoreset=False`` leaves out the fresh random reset that the training wrapper draws
    every step (selected only where an episode ended), to measure what it costs.

    Returns:
        An :class:`EnvBenchResult` with the median over ``repeats`` timed calls.
    """
    for name, value in (("num_envs", num_envs), ("steps", steps), ("repeats", repeats)):
        if value <= 0:
            raise ConfigError(f"{name} must be a positive integer, got {value}")
    env = envs.make(task, **task_overrides)
    batched = _batched_env(env, num_envs, autoreset)
    key = jax.random.PRNGKey(seed)
    key, reset_key = jax.random.split(key)
    state = jax.device_put(jax.jit(batched.reset)(reset_key))
    key = jax.device_put(key)
    start = time.perf_counter()
    rollout = _random_rollout(batched, num_envs, env.action_size, steps)
    compiled = jax.jit(rollout, donate_argnums=(0,)).lower(state, key).compile()
    compile_s = time.perf_counter() - start
    times, all_finite = _time_rollouts(compiled, state, key, repeats)
    seconds = statistics.median(times)
    env_steps_per_s = num_envs * steps / seconds
    return EnvBenchResult(
        task=task,
        num_envs=num_envs,
        steps=steps,
        repeats=repeats,
        device=device_name(),
        compile_s=compile_s,
        step_ms=1000.0 * seconds / steps,
        env_steps_per_s=env_steps_per_s,
        physics_steps_per_s=env_steps_per_s * env.physics_steps_per_step,
        physics_steps_per_step=env.physics_steps_per_step,
        finite=all_finite,
        autoreset=autoreset,
    )


def _batched_env(env, num_envs: int, autoreset: bool):
    """``num_envs`` copies of ``env``: the training wrapper, or without its auto-reset."""
    if autoreset:
        return envs.wrap_for_training(env, num_envs)
    from envs.wrappers import EpisodeWrapper, VmapWrapper

    return VmapWrapper(EpisodeWrapper(env), num_envs)


def _random_rollout(batched, num_envs: int, action_size: int, steps: int):
    """``rollout(state, key) -> (state, key, all observations finite)``: ``steps`` batched
    steps with uniform random actions, one ``lax.scan``."""

    def rollout(state, key):
        def body(carry, _):
            state, key = carry
            key, action_key = jax.random.split(key)
            action = jax.random.uniform(action_key, (num_envs, action_size), minval=-1.0, maxval=1.0)
            state = batched.step(state, action)
            return (state, key), jnp.all(jnp.isfinite(state.obs))

        (state, key), finite = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key, jnp.all(finite)

    return rollout


def _time_rollouts(compiled, state, key, repeats: int) -> tuple[list[float], bool]:
    """One warm-up call, then the wall times of ``repeats`` calls (each blocked on) and
    whether every call stayed finite."""
    state, key, finite = compiled(state, key)  # warm-up
    jax.block_until_ready(state)
    all_finite = bool(finite)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, key, finite = compiled(state, key)
        jax.block_until_ready((state, finite))
        times.append(time.perf_counter() - start)
        all_finite &= bool(finite)
    return times, all_finite


@dataclasses.dataclass(frozen=True)
class TrainBenchResult:
    algo: str
    task: str
    num_envs: int
    seeds: int
    devices: int
    model_size: str
    utd: float
    device: str
    compile_s: float  # tracing, lowering and XLA's compile of the chunk (or loading it from the cache)
    chunk_s: float  # median wall time of one steady-state chunk
    steps_per_chunk: int  # agent steps per seed
    updates_per_chunk: int  # gradient updates per seed
    peak_memory_gib: float = float("nan")  # device peak (host process peak on CPU) after the timed chunks
    stages: "StageTimes | None" = None
    lower_s: float = float("nan")  # the part of compile_s spent in Python: tracing and lowering to HLO

    @property
    def env_steps_per_s(self) -> float:
        """Agent steps per second, per seed."""
        return self.steps_per_chunk / self.chunk_s

    @property
    def updates_per_s(self) -> float:
        """Gradient updates per second, per seed."""
        return self.updates_per_chunk / self.chunk_s

    @property
    def hours_per_million(self) -> float:
        """Extrapolated wall time of 1M agent steps (all seeds at once)."""
        return 1e6 / self.env_steps_per_s / 3600.0

    @property
    def step_ms_per_seed(self) -> float:
        """Wall time per agent step per seed: chunk time over (agent steps x seeds)."""
        return 1000.0 * self.chunk_s / (self.steps_per_chunk * self.seeds)

    @property
    def update_ms(self) -> float:
        """Chunk time per update of one seed (planning and physics included)."""
        return 1000.0 * self.chunk_s / self.updates_per_chunk

    def markdown_row(self) -> str:
        return (
            f"| {self.device} | {self.algo} | {self.task} | {self.model_size} | {self.num_envs} | {self.seeds} |"
            f" {self.devices} | {self.utd:g} | {self.compile_s:.1f} | {self.env_steps_per_s:,.1f} |"
            f" {self.updates_per_s:,.1f} | {self.step_ms_per_seed:.3f} | {self.hours_per_million:.2f} |"
        )


def bench_train(cfg, chunks: int = 3, stages: bool = False, compile_only: bool = False) -> TrainBenchResult | float:
    """Steady-state throughput of the training chunk for ``cfg`` (validated by the caller:
    :func:`gem_mjx.cli.bench_train_arguments` or ``config.validate``).

    The seed phase is shortened to one chunk so that the first (warm-up) chunk covers it and
    its pretraining updates; a second warm-up chunk runs steady state; then ``chunks``
    chunks are timed (median). ``stages=True`` then times planning, physics and one update
    each alone (:func:`bench_stages`). ``compile_only=True`` returns the chunk's compile
    seconds once compiled (to fill a persistent compilation cache ahead of timed runs).
    """
    from gem_mjx.host.resources import peak_memory
    from gem_mjx.schedule import make_schedule
    from gem_mjx.train import make_env, make_train

    if chunks <= 0:
        raise ConfigError(f"chunks must be a positive integer, got {chunks}")
    env = make_env(cfg)
    steps_per_chunk = make_schedule(cfg, env).steps_per_chunk
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed_steps=steps_per_chunk))
    trainer = make_train(cfg, env)
    carry = trainer.init(cfg.train.seed)
    start = time.perf_counter()
    lowered = trainer.chunk.lower(carry)
    lower_s = time.perf_counter() - start
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    if compile_only:
        return compile_s
    for _ in range(2):  # seed phase + pretraining, then one steady chunk
        carry, summary = compiled(carry)
    jax.block_until_ready(carry)
    times = []
    for _ in range(chunks):
        start = time.perf_counter()
        carry, summary = compiled(carry)
        jax.block_until_ready((carry, summary))
        times.append(time.perf_counter() - start)
    chunk_s = statistics.median(times)
    peak_gib = peak_memory(trainer)["peak_memory_bytes"] / 2**30
    stage_times = bench_stages(trainer, carry, 1000.0 * chunk_s / trainer.schedule.scan_steps) if stages else None
    return TrainBenchResult(
        algo=cfg.train.algo, task=cfg.env.task, num_envs=cfg.env.num_envs, seeds=cfg.train.seeds,
        devices=trainer.mesh.devices.size,
        model_size=cfg.model.size, utd=cfg.train.utd, device=device_name(), compile_s=compile_s,
        chunk_s=chunk_s, steps_per_chunk=trainer.schedule.steps_per_chunk,
        updates_per_chunk=trainer.schedule.updates_per_step * trainer.schedule.scan_steps,
        peak_memory_gib=peak_gib, stages=stage_times, lower_s=lower_s,
    )


# ----------------------------------------------------------------------------- stages


@dataclasses.dataclass(frozen=True)
class StageTimes:
    """Each stage of the scan step timed alone on the trained carry (all seeds at once), and
    the FLOPs of its matmuls per seed (:func:`matmul_gflop`)."""

    plan_ms: float  # one batched plan of num_envs envs
    physics_ms: float  # one batched env step (auto-reset included)
    update_ms: float  # one gradient update, batch sampling included
    scan_step_ms: float  # one full scan step of the chunk (measured by bench_train)
    updates_per_step: int
    plan_gflop: float  # per seed
    update_gflop: float  # per seed
    update_kernels: int  # kernel launches in one compiled update (all seeds), from its HLO

    @property
    def predicted_step_ms(self) -> float:
        return self.plan_ms + self.physics_ms + self.updates_per_step * self.update_ms


def _median_time(compiled, args, repeats: int) -> float:
    jax.block_until_ready(compiled(*args))  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


_FUNC = re.compile(r"\s*func\.func (?:public |private )?@([\w.$-]+)\(")
_DOT = re.compile(r"stablehlo\.dot_general.*?contracting_dims = \[([\d, ]*)\] x \[[\d, ]*\].*?"
                  r": \(tensor<([^>]*)>, tensor<[^>]*>\) -> tensor<([^>]*)>")
_CALL = re.compile(r"call @([\w.$-]+)\(")


def _shape(tensor_type: str) -> list[int]:
    return [int(d) for d in tensor_type.split("x")[:-1]]  # "16x512xf32" -> [16, 512]


def matmul_gflop(lowered) -> float:
    """FLOPs of the matmuls (``dot_general``) of a lowered, loop-free computation, in GFLOP:
    2 * output size * contracted size each, read from its StableHLO, every function counted
    once per call and the branches of a ``lax.cond`` (lazy reanalyze) left out. The same on
    every backend: XLA's own cost analysis of the compiled GPU program counted a thirteenth
    of the plan's matmul FLOPs on an H200 (the cuBLAS calls, most likely). The matmuls are
    98% of the CPU cost analysis's count for gem's plan and update at the 5M model."""
    own, calls = {}, {}
    name, depth, branch_depths = None, 0, []  # brace depths at which cond branches opened
    for line in lowered.as_text().splitlines():
        if (func := _FUNC.match(line)) is not None:
            name = func.group(1)
            own[name], calls[name] = 0, []
        if name is not None and not branch_depths:
            for contracting, lhs, out in _DOT.findall(line):
                lhs_shape = _shape(lhs)
                contracted = math.prod(lhs_shape[int(d)] for d in contracting.split(",") if d.strip())
                own[name] += 2 * math.prod(_shape(out)) * contracted
            calls[name] += _CALL.findall(line)
        if '"stablehlo.case"' in line or '"stablehlo.if"' in line:
            branch_depths.append(depth)
        depth += line.count("{") - line.count("}")
        while branch_depths and depth <= branch_depths[-1]:
            branch_depths.pop()

    @functools.cache
    def total(callee):
        return own[callee] + sum(total(c) for c in calls[callee])

    return total("main") / 1e9


_NOT_KERNELS = ("parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all", "partition-id",
                "replica-id")


def count_kernels(compiled) -> int:
    """Instructions of the compiled entry computation that run as kernels (fusions, library
    calls, copies): an estimate of the launches, since loops are absent from what we count."""
    text = compiled.as_text()
    entry = text[text.index("\nENTRY"):]
    entry = entry[:entry.index("\n}")]
    count = 0
    for line in entry.splitlines()[1:]:
        if "=" not in line:
            continue
        op = re.search(r"\s([a-z][\w\-.]*)\(", line.split("=", 1)[1])
        count += op is not None and op.group(1) not in _NOT_KERNELS
    return count


def stage_programs(trainer, calls: int = 32) -> dict:
    """Plan, physics and update as functions of (seeds, keys) that run ``calls`` of their
    stage in one ``lax.scan`` (or ``fori_loop``) for every seed at once, to be jitted and timed."""
    stages = trainer.stages
    num_envs, action_dim = trainer.cfg.env.num_envs, trainer.env.action_size

    def plans(seeds, keys):
        def per_seed(sc, key):
            def body(means, k):
                return stages["act"](sc.agent, sc.env_state.obs, means, k).branch_means, None

            return jax.lax.scan(body, sc.plan_mean, jax.random.split(key, calls))[0]

        return jax.vmap(per_seed)(seeds, keys)

    def physics(seeds, keys):
        def per_seed(sc, key):
            def body(state, k):
                action = jax.random.uniform(k, (num_envs, action_dim), minval=-1.0, maxval=1.0)
                return stages["env_step"](state, action), None

            return jax.lax.scan(body, sc.env_state, jax.random.split(key, calls))[0].obs

        return jax.vmap(per_seed)(seeds, keys)

    def updates(seeds, keys):
        def per_seed(sc, key):
            def body(i, carry):
                state, replay = carry
                state, replay, _ = stages["update"](state, replay, i + 1, jax.random.fold_in(key, i))
                return state, replay

            return jax.lax.fori_loop(0, calls, body, (sc.agent, sc.replay))[0].params

        return jax.vmap(per_seed)(seeds, keys)

    return {"plan": plans, "physics": physics, "update": updates}


def time_stage(program, seeds, repeats: int = 5, calls: int = 32) -> float:
    """Milliseconds per call of one of :func:`stage_programs` (built with ``calls``)."""
    keys = jax.random.split(jax.random.PRNGKey(1), jax.tree.leaves(seeds)[0].shape[0])
    compiled = jax.jit(program).lower(seeds, keys).compile()
    return 1000.0 * _median_time(compiled, (seeds, keys), repeats) / calls


def bench_stages(trainer, carry, scan_step_ms: float, repeats: int = 5, calls: int = 32) -> StageTimes:
    """Time plan, physics and update each alone, ``calls`` of them in one jitted scan, on
    ``carry`` (past the seed phase, so the replay holds data)."""
    seeds = carry.seeds
    keys = jax.random.split(jax.random.PRNGKey(1), trainer.cfg.train.seeds)
    timed = {name: time_stage(program, seeds, repeats, calls)
             for name, program in stage_programs(trainer, calls).items()}

    plan_gflop, update_gflop = stage_gflops(trainer)
    one = lambda agent, replay, key: trainer.stages["update"](agent, replay, 1, key)[0]  # noqa: E731
    vmapped = jax.jit(jax.vmap(one)).lower(seeds.agent, seeds.replay, keys).compile()
    return StageTimes(plan_ms=timed["plan"], physics_ms=timed["physics"], update_ms=timed["update"],
                      scan_step_ms=scan_step_ms, updates_per_step=trainer.schedule.updates_per_step,
                      plan_gflop=plan_gflop, update_gflop=update_gflop, update_kernels=count_kernels(vmapped))


def lowered_stages(trainer) -> tuple:
    """One batched plan (num_envs envs) and one update of one seed, lowered from the carry's
    shapes (nothing is allocated or compiled), loop-free: the planner's iterations unrolled."""
    from gem_mjx.train import make_train

    cfg = trainer.cfg
    unrolled = make_train(dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, unroll_iterations=True)),
                          trainer.env).stages
    sc = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), trainer.carry_shapes().seeds)
    key = jax.random.PRNGKey(2)
    plan = jax.jit(unrolled["act"]).lower(sc.agent, sc.env_state.obs, sc.plan_mean, key)
    one = lambda agent, replay, key: trainer.stages["update"](agent, replay, 1, key)[0]  # noqa: E731
    return plan, jax.jit(one).lower(sc.agent, sc.replay, key)


def stage_gflops(trainer) -> tuple[float, float]:
    """Matmul GFLOP of one batched plan and of one update, per seed (:func:`lowered_stages`)."""
    plan, update = lowered_stages(trainer)
    return matmul_gflop(plan), matmul_gflop(update)


_BYTES_PER_ELEMENT = {"f64": 8, "s64": 8, "u64": 8, "f32": 4, "s32": 4, "u32": 4, "bf16": 2, "f16": 2,
                      "s8": 1, "u8": 1, "pred": 1}
_ARRAY = re.compile(r"\b(" + "|".join(_BYTES_PER_ELEMENT) + r")\[([0-9,]*)\]")
_INSTRUCTION = re.compile(r"\s*(?:ROOT )?%([\w.\-]+) = (.+?) ([a-z][\w\-]*)\((.*)")
_NO_TRAFFIC = ("parameter", "constant", "get-tuple-element", "tuple", "bitcast")


def _array_bytes(shape: str) -> int:
    return sum(math.prod(int(d) for d in dims.split(",") if d) * _BYTES_PER_ELEMENT[dtype]
               for dtype, dims in _ARRAY.findall(shape))


def entry_traffic(compiled) -> list[tuple[int, str, str]]:
    """(bytes, shape, source op name) of each op of the compiled entry computation, largest
    first: its output plus its operands, what one kernel of it reads and writes. A parameter
    named ``replay*`` counts 0 as an operand: a gather reads only the rows it outputs."""
    text = compiled.as_text()
    sizes = {}
    for line in text.splitlines():
        if (m := _INSTRUCTION.match(line)) is not None:
            replay = m.group(3) == "parameter" and m.group(1).startswith("replay")
            sizes[m.group(1)] = 0 if replay else _array_bytes(m.group(2).split("{")[0])
    ops = []
    for line in text[text.index("\nENTRY"):].splitlines():
        m = _INSTRUCTION.match(line)
        if m is None or m.group(3) in _NO_TRAFFIC:
            continue
        operands = re.findall(r"%([\w.\-]+)", m.group(4).split(")", 1)[0])
        source = re.search(r'op_name="([^"]+)"', line)
        ops.append((sizes[m.group(1)] + sum(sizes.get(o, 0) for o in operands), m.group(2).split("{")[0],
                    source.group(1) if source else "?"))
    return sorted(ops, reverse=True)


# ----------------------------------------------------------------------------- hardware


@dataclasses.dataclass(frozen=True)
class MatmulRate:
    rows: int
    width: int
    dtype: str
    ms: float  # one 3-layer MLP forward
    tflops: float


def bench_matmul(rows: int, width: int = 512, layers: int = 3, dtype: str = "float32", calls: int = 50,
                 repeats: int = 5) -> MatmulRate:
    """Rate of a ``layers``-deep ``width``-wide MLP forward at ``rows`` rows (ReLU between
    layers, as a network would run), ``calls`` dependent forwards per timed call."""
    key = jax.random.PRNGKey(0)
    kernels = [jax.random.normal(k, (width, width), dtype) / width ** 0.5 for k in jax.random.split(key, layers)]
    x = jax.random.normal(key, (rows, width), dtype)

    def forward(x, kernels):
        def body(h, _):
            for w in kernels:
                h = jax.nn.relu(h @ w)
            return h, None

        return jax.lax.scan(body, x, None, length=calls)[0]

    compiled = jax.jit(forward).lower(x, kernels).compile()
    seconds = _median_time(compiled, (x, kernels), repeats) / calls
    flops = 2.0 * rows * width * width * layers
    return MatmulRate(rows=rows, width=width, dtype=dtype, ms=1000.0 * seconds, tflops=flops / seconds / 1e12)


def dot_chain(n: int, size: int = 16):
    """A jitted chain of ``n`` dependent tiny matmuls: one kernel each (nothing to fuse)."""
    w = jnp.eye(size, dtype=jnp.float32) * 0.999
    x = jnp.ones((size, size), jnp.float32)

    def chain(x, w):
        for _ in range(n):
            x = x @ w
        return x

    return jax.jit(chain).lower(x, w).compile(), (x, w)


def bench_launch(ops: int = 400, repeats: int = 5) -> float:
    """Microseconds per kernel of a chain of tiny dependent kernels (launch-bound)."""
    compiled, args = dot_chain(ops)
    return 1e6 * _median_time(compiled, args, repeats) / max(count_kernels(compiled), 1)
