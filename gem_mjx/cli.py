"""The ``gem-mjx`` command.

    gem-mjx tasks                       list environments
    gem-mjx algos                       list algorithm variants
    gem-mjx config [key=value ...]      print the fully resolved config
    gem-mjx train  [key=value ...]      run a training job
    gem-mjx train  resume=RUN_DIR [resume_step=N steps=N ...]   continue it from a checkpoint
    gem-mjx bench env task=NAME num_envs=N [steps=100 repeats=5 ...]
    gem-mjx bench train algo=tdmpc2 task=NAME num_envs=N seeds=S [chunks=3 stages=false ...]
    gem-mjx bench hardware              matmul rates and kernel launch cost of the device
    gem-mjx report RUN_DIR [RUN_DIR ...] [out=DIR exclude=reach reference=FILE.json at=STEP]
    gem-mjx record RUN_DIR [episodes=1 seed=I out=FILE.rrd] | --from-npz FILE.npz [out=FILE.rrd]

Errors in arguments print one line ``gem-mjx: error: ...`` and exit with status 2; ``train``
exits with 1 when a checkpoint cannot be written and 3 when every seed froze. This module
owns the command line only (parsing, dispatch, tables, the compilation cache); each command's
work is in ``gem_mjx.host`` (train, bench, report, record), imported when it runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml

from gem_mjx import config as config_lib
from gem_mjx.config import Config, ConfigError

# `gem-mjx train`'s exit status when every seed froze (1: a checkpoint could not be written,
# 2: bad input, 130: aborted by a second Ctrl-C).
EXIT_ALL_FROZEN = 3

_BENCH_ENV_KEYS = {"task": str, "num_envs": int, "steps": int, "repeats": int, "seed": int, "autoreset": bool}


def _cmd_tasks(args) -> int:
    import envs

    width = max(len(n) for n in envs.names())
    for name in envs.names():
        print(f"{name:<{width}}  {envs.summary(name)}")
    return 0


def _cmd_algos(args) -> int:
    names = config_lib.algo_config_names()
    if not names:
        print(f"no algorithm variant found: {config_lib.config_dir()} holds no <algo>.yaml (reinstall gem-mjx)")
        return 0
    width = max(len(n) for n in names)
    for name in names:
        print(f"{name:<{width}}  {config_lib.algo_description(name)}")
    return 0


def _cmd_config(args) -> int:
    cfg = config_lib.validate(config_lib.load(args.overrides))
    print(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False), end="")
    return 0


def _cmd_train(args) -> int:
    from gem_mjx.host import loop
    from gem_mjx.host import run_dir as run_dir_lib

    options, rest = _take_options(args.overrides, {"resume": str, "resume_step": int, "overwrite": bool})
    resume, resume_step, overwrite = options.get("resume"), options.get("resume_step"), options.get("overwrite", False)
    if resume is not None and overwrite:
        raise ConfigError("resume= and overwrite=true exclude each other")
    if resume_step is not None and resume is None:
        raise ConfigError("resume_step= needs resume=RUN_DIR")
    cfg = run_dir_lib.resume_config(resume, rest) if resume is not None else config_lib.load(rest)
    try:  # loop.train validates the config before any work
        result = loop.train(cfg, resume=resume, resume_step=resume_step, overwrite=overwrite)
    except KeyboardInterrupt:  # a second Ctrl-C: loop.train said which checkpoint is intact
        return 130
    if result.all_frozen:
        return EXIT_ALL_FROZEN
    return 1 if result.failed else 0


def _take_options(overrides, keys: dict) -> tuple[dict, list[str]]:
    """The command's own ``key=value`` options (typed by ``keys``) out of ``overrides``; the
    rest, config overrides, as ``key=value`` strings."""
    options, rest = {}, []
    for key, raw in config_lib.parse_overrides(overrides):
        if key in keys:
            options[key] = raw if keys[key] is str else config_lib.parse_value(key, raw, keys[key])
        else:
            rest.append(f"{key}={raw}")
    return options, rest


def _split_items(items, keys: dict, command: str, valid: str) -> tuple[list[str], dict]:
    """Positional paths and typed ``key=value`` options of ``report``/``record``."""
    paths, options = [], {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            paths.append(item)
        elif key in keys:
            options[key] = config_lib.parse_value(key, value, keys[key])
        else:
            raise ConfigError(f"unknown {command} option '{key}'; valid: {valid}")
    return paths, options


def _cmd_report(args) -> int:
    from gem_mjx.host import report

    dirs, options = _split_items(args.items, {"out": str, "exclude": str, "reference": str, "at": int}, "report",
                                 "out=DIR, exclude=SUFFIX[,SUFFIX] (or none), reference=FILE.json, at=STEP")
    exclude = options.get("exclude", "reach")
    exclude = () if exclude in ("", "none") else tuple(exclude.split(","))
    report.report(dirs, out=options.get("out", "report"), exclude=exclude, reference=options.get("reference"),
                  at=options.get("at"))
    return 0


def _cmd_record(args) -> int:
    from gem_mjx.host import recording

    dirs, options = _split_items(args.items, {"episodes": int, "seed": int, "out": str}, "record",
                                 "episodes=N, seed=I, out=FILE.rrd")
    if args.from_npz:
        if dirs or set(options) - {"out"}:
            raise ConfigError("--from-npz takes only out=FILE.rrd")
        recording.from_npz(args.from_npz, options.get("out"))
        return 0
    if len(dirs) != 1:
        raise ConfigError(f"record needs exactly one RUN_DIR (or --from-npz FILE.npz), got {len(dirs)}")
    recording.record_run(dirs[0], **options)
    return 0


def _cmd_bench(args) -> int:
    from gem_mjx.host import bench

    if args.target == "train":
        return _bench_train(args)
    if args.target == "hardware":
        return _bench_hardware(args)
    values: dict = {
        "task": config_lib.EnvConfig().task, "num_envs": 16, "steps": 100, "repeats": 5, "seed": 0, "autoreset": True,
    }
    task_raw: dict[str, str] = {}
    for key, raw in config_lib.parse_overrides(args.overrides):
        if key in _BENCH_ENV_KEYS:
            values[key] = config_lib.parse_value(key, raw, _BENCH_ENV_KEYS[key])
        else:
            task_raw[key] = raw
    import envs

    if values["task"] not in envs.names():
        raise ConfigError(f"unknown task '{values['task']}'; valid tasks: {', '.join(envs.names())}")
    overrides = bench.parse_task_overrides(values["task"], task_raw)
    result = bench.bench_env(**values, **overrides)
    _print_bench_table(result)
    return 0 if result.finite else 1


def bench_train_arguments(overrides) -> tuple[Config, dict]:
    """The validated config and the options (chunks, stages, compile_only) of ``bench train``."""
    options, rest = _take_options(overrides, {"chunks": int, "stages": bool, "compile_only": bool})
    options = {"chunks": 3, "stages": False, "compile_only": False, **options}
    return config_lib.validate(config_lib.load(rest)), options


def _bench_train(args) -> int:
    from gem_mjx.host import bench

    cfg, options = bench_train_arguments(args.overrides)
    chunks, stages, compile_only = options["chunks"], options["stages"], options["compile_only"]
    if compile_only:
        print(f"compiled the training chunk in {bench.bench_train(cfg, compile_only=True):.1f} s")
        return 0
    r = bench.bench_train(cfg, chunks=chunks, stages=stages)
    header = ("algo", "task", "model", "num_envs", "seeds", "devices", "utd", "compile s", "env steps/s/seed",
              "updates/s/seed", "ms/update", "ms/step/seed", "h per 1M steps", "peak GiB")
    row = (r.algo, r.task, r.model_size, str(r.num_envs), str(r.seeds), str(r.devices), f"{r.utd:g}",
           f"{r.compile_s:.1f}", f"{r.env_steps_per_s:,.1f}", f"{r.updates_per_s:,.1f}", f"{r.update_ms:.2f}",
           f"{r.step_ms_per_seed:.3f}", f"{r.hours_per_million:.2f}", f"{r.peak_memory_gib:.2f}")
    _print_rows(f"gem-mjx bench train on {r.device}", header, row)
    print(f"({r.steps_per_chunk} agent steps and {r.updates_per_chunk} updates per seed per chunk, median of"
          f" {chunks} chunks after 2 warm-up chunks; ms/update includes planning and physics)")
    print(f"compile: {r.lower_s:.1f} s tracing and lowering, {r.compile_s - r.lower_s:.1f} s XLA (or the cache)")
    print("markdown row:", r.markdown_row())
    if r.stages is not None:
        st = r.stages
        header = ("plan ms", "physics ms", "update ms", "updates/step", "predicted step ms", "measured step ms",
                  "plan matmul GFLOP/seed", "update matmul GFLOP/seed", "plan TFLOP/s", "update TFLOP/s", "kernels/update")
        rate = lambda gflop, ms: f"{gflop * r.seeds / ms:.2f}" if ms > 0 else "-"  # noqa: E731  (GFLOP/ms = TFLOP/s)
        row = (f"{st.plan_ms:.3f}", f"{st.physics_ms:.3f}", f"{st.update_ms:.3f}", str(st.updates_per_step),
               f"{st.predicted_step_ms:.2f}", f"{st.scan_step_ms:.2f}", f"{st.plan_gflop:.3f}", f"{st.update_gflop:.3f}",
               rate(st.plan_gflop, st.plan_ms), rate(st.update_gflop, st.update_ms), str(st.update_kernels))
        _print_rows("stages alone (all seeds at once; the FLOPs of their matmuls, counted in StableHLO)", header, row)
        print("stages row: | " + " | ".join(row) + " |")
    return 0


def _bench_hardware(args) -> int:
    from gem_mjx.host import bench

    if args.overrides:
        raise ConfigError(f"bench hardware takes no options, got {' '.join(args.overrides)}")
    device = bench.device_name()
    print(f"gem-mjx bench hardware on {device}: 3-layer 512-wide MLP forward")
    rows = (512, 4096, 65536) if jax_platform() != "cpu" else (512, 4096)
    for dtype in ("float32", "bfloat16"):
        for n in rows:
            m = bench.bench_matmul(n, dtype=dtype)
            print(f"matmul row: | {device} | {m.rows} | {m.width} | {m.dtype} | {m.ms:.4f} | {m.tflops:.1f} |")
    print(f"launch row: | {device} | {bench.bench_launch():.2f} us per unfused kernel |")
    return 0


def jax_platform() -> str:
    import jax

    return jax.devices()[0].platform


def _print_rows(title, header, row) -> None:
    widths = [max(len(h), len(c)) for h, c in zip(header, row)]
    print(title)
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    print("  ".join(c.rjust(w) for c, w in zip(row, widths)))


def _print_bench_table(result) -> None:
    header = ("task", "num_envs", "autoreset", "compile s", "ms/step", "env steps/s", "physics steps/s", "finite")
    row = (
        result.task, str(result.num_envs), "on" if result.autoreset else "off", f"{result.compile_s:.1f}", f"{result.step_ms:.2f}",
        f"{result.env_steps_per_s:,.0f}", f"{result.physics_steps_per_s:,.0f}", str(result.finite),
    )
    _print_rows(f"gem-mjx bench env on {result.device}", header, row)
    print(
        f"({result.steps} agent steps per timed call, median of {result.repeats} calls after warm-up;"
        f" {result.physics_steps_per_step} physics steps per agent step)"
    )
    print("markdown row:", result.markdown_row())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gem-mjx",
        description="GEM-MPC and planning-based model-based RL on MuJoCo MJX, fully on the accelerator.",
        epilog="Config keys are section.field or a unique field name: see `gem-mjx config`.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("tasks", help="list registered environments")
    p.set_defaults(func=_cmd_tasks)
    p = sub.add_parser("algos", help="list algorithm variants")
    p.set_defaults(func=_cmd_algos)

    p = sub.add_parser("config", help="print the fully resolved config for the given overrides")
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser(
        "train",
        help="run a training job",
        description="Run a training job, e.g. gem-mjx train algo=gem task=humanoid-walk steps=1000000 seeds=5",
    )
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="config overrides; preset=cpu for a tiny model, config=RUN/config.yaml to reproduce")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser(
        "bench",
        help="measure steady-state throughput",
        description="gem-mjx bench env task=NAME num_envs=N [steps=100 repeats=5 seed=0 autoreset=true"
        " <task override>=...] | gem-mjx bench train algo=tdmpc2 task=NAME num_envs=N seeds=S [chunks=3"
        " <config key>=... stages=false] | gem-mjx bench hardware (matmul rates, kernel launch cost)",
    )
    p.add_argument("target", choices=["env", "train", "hardware"], help="what to measure")
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser(
        "report",
        help="IQM with 95%% bootstrap CIs, learning curves and gate rates from run dirs",
        description="gem-mjx report RUN_DIR [RUN_DIR ...] [out=report exclude=reach reference=FILE.json at=STEP]:"
        " per-task and aggregate IQM of final evaluation returns (stratified bootstrap), report.md,"
        " learning_curves.png, gate_rates.png",
    )
    p.add_argument("items", nargs="+", metavar="RUN_DIR|key=value")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser(
        "record",
        help="evaluation episodes of a run as a Rerun recording (.rrd; .npz without rerun-sdk)",
        description="gem-mjx record RUN_DIR [episodes=1 seed=I out=FILE.rrd] plays evaluation episodes of the"
        " run's agent on device and writes them with the run's training curves; gem-mjx record --from-npz"
        " FILE.npz [out=FILE.rrd] converts arrays saved where rerun-sdk was missing",
    )
    p.add_argument("items", nargs="*", metavar="RUN_DIR|key=value")
    p.add_argument("--from-npz", metavar="FILE.npz", help="convert saved rollout arrays into a .rrd")
    p.set_defaults(func=_cmd_record)
    return parser


# Commands that compile: they read and fill JAX's persistent compilation cache, so that a
# second run of the same program (a resume, a repeated sweep) skips its compile (80-160 s for
# the 5M GEM-MPC chunk on a GPU).
_COMPILING_COMMANDS = ("train", "bench", "record")


def compilation_cache_dir(environ=os.environ) -> str | None:
    """Where the CLI keeps compiled programs: JAX's own ``JAX_COMPILATION_CACHE_DIR`` if set
    (JAX then applies it itself), else ``GEM_MJX_JAX_CACHE`` (``off`` disables the cache), else
    ``~/.cache/gem-mjx/jax``. None: leave JAX's configuration alone."""
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    chosen = environ.get("GEM_MJX_JAX_CACHE")
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "off", "none", "0") else chosen
    return str(Path.home() / ".cache" / "gem-mjx" / "jax")


def main(argv: list[str] | None = None) -> int:
    import envs  # no JAX: cheap

    envs.set_cpu_xla_flags()  # before the first computation (XLA:CPU's scheduler deadlock)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in _COMPILING_COMMANDS and (cache := compilation_cache_dir()) is not None:
        import jax

        if not jax.config.jax_compilation_cache_dir:  # a caller's (the tests') setting wins
            jax.config.update("jax_compilation_cache_dir", cache)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"gem-mjx: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
