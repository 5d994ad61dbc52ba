"""Re-record tests/data/tdmpc2_reference_metrics.json: the first log point of test_train's TD-MPC2 job.

    python -m tests.helpers.record_tdmpc2_reference OUT.json [--compare REFERENCE.json]

Runs the job's first chunk (seed phase + pretraining; what later chunks do cannot change it)
and writes its per-seed records, or with ``--compare`` prints the largest relative
difference from a recorded file (run it under ``XLA_FLAGS=--xla_cpu_max_isa=...`` to see how
far another instruction set moves the numbers).
"""

import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: its helpers, as under pytest
from helpers import with_fast_compile  # noqa: E402

os.environ["XLA_FLAGS"] = with_fast_compile(os.environ.get("XLA_FLAGS", ""))  # the suite's flags (conftest.py)

from gem_mjx import config  # noqa: E402
from gem_mjx.host import loop  # noqa: E402
from gem_mjx.host import run_dir as run_dir_lib  # noqa: E402
from tests.test_train import TRAIN_ARGS  # noqa: E402

LEFT_OUT = ("pi/entropy", "pi/scaled_entropy", "pi/log_std")
# Logged only because this short run ends at its first log point (the 2000-step job's first
# record has none of them): its final evaluation, compile time and memory.
END_OF_RUN = ("eval/return", *run_dir_lib.TIMING_KEYS)


def first_log_point() -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        args = [a if not a.startswith("steps=") else "steps=1000" for a in TRAIN_ARGS]
        result = loop.train(config.load(args + [f"run_dir={Path(tmp) / 'run'}"]), echo=lambda *_: None)
        records = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in LEFT_OUT + END_OF_RUN} for r in records if r["step"] == 1000]


def largest_difference(got: list[dict], want: list[dict]) -> tuple[float, str]:
    worst = (0.0, "")
    by_seed = {r["seed"]: r for r in got}
    for w in want:
        for key, value in w.items():
            if isinstance(value, (int, float)) and value is not None and key not in ("step", "seed"):
                have = by_seed[w["seed"]][key]
                diff = abs(have - value) / max(abs(value), 1e-6)
                worst = max(worst, (diff, key))
    return worst


def main(argv):
    records = first_log_point()
    if "--compare" in argv:
        want = json.loads(Path(argv[argv.index("--compare") + 1]).read_text())["records"]
        diff, key = largest_difference(records, want)
        print(json.dumps({"largest_relative_difference": round(diff, 5), "metric": key}))
        return
    Path(argv[0]).write_text(json.dumps({"args": TRAIN_ARGS, "records": records}, indent=0))


if __name__ == "__main__":
    main(sys.argv[1:])
