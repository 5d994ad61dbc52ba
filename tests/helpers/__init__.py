"""Helpers of the test suite: subprocess scripts, references, and the settings they share."""

import os

# XLA's lowest CPU optimization level, LLVM without its expensive passes, and XLA:CPU's
# elemental IR emitters instead of its MLIR fusion emitters (XLA's compile of a tiny GEM-MPC
# chunk 29.0 -> 23.3 s, of a humanoid-walk rollout 22.9 -> 18.7 s, two runs each alternating,
# 2-core CPU, 2026-12-25; results differ in the last bits only). The suite's cost is compiling
# (tiny models, short runs), not running the compiled code, so conftest.py sets these for the
# test processes and, through the environment, for every subprocess they start.
FAST_COMPILE = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                "--xla_cpu_use_fusion_emitters=false")


def with_fast_compile(flags: str) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with :data:`FAST_COMPILE` added once."""
    return flags if FAST_COMPILE in flags else f"{flags} {FAST_COMPILE}".strip()


def optimized_env() -> dict:
    """This process's environment without :data:`FAST_COMPILE`: for the few subprocesses whose
    cost is running the compiled code (the learning check, physics rollouts), which runs
    slower compiled at -O0 (tests/test_train.py's docstring has the measurement)."""
    flags = os.environ.get("XLA_FLAGS", "").replace(FAST_COMPILE, "").strip()
    return {**os.environ, "XLA_FLAGS": flags}
