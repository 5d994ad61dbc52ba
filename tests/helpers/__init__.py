"""Helpers of the test suite: subprocess scripts, references, and the settings they share."""

import os

# XLA's lowest CPU optimization level and LLVM without its expensive passes: for subprocesses
# whose cost is compiling (tiny models, short runs), not running the compiled code.
FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def fast_compile_env() -> dict:
    """This process's environment with :data:`FAST_COMPILE` added to ``XLA_FLAGS``."""
    return {**os.environ, "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE).strip()}
