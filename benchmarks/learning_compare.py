"""Learning on cartpole-balance, any variant, the settings of tests/test_train.py's GEM-MPC job.

    python benchmarks/learning_compare.py ALGO [key=value ...]     (e.g. seeds=8 on a GPU)

Trains ``preset=cpu`` on cartpole-balance (4 envs, 8000 steps, 3 seeds, 8 evaluation
episodes per seed at the end), as the learning test does (with 2 seeds), and prints the final evaluation
return of each seed. A random policy scores about 327 +- 64 here.
"""

import shutil
import sys
import tempfile
import time
from pathlib import Path

from gem_mjx import config  # noqa: E402
from gem_mjx.host import loop  # noqa: E402
from gem_mjx.host.run_dir import read_metrics  # noqa: E402

# tests/test_train.py's GEM_ARGS without its algo, with 3 seeds.
TRAIN_ARGS = [
    "preset=cpu", "task=cartpole-balance", "seeds=3", "num_envs=4", "steps=8000", "seed_steps=1000",
    "log_every=1000", "eval_every=8000", "eval_episodes=8", "capacity=20000", "progress=false",
]


def main(algo: str, extra: list[str]) -> None:
    run_dir = Path(tempfile.mkdtemp()) / "run"
    args = [a for a in TRAIN_ARGS if not a.startswith("algo=")] + [f"algo={algo}", f"run_dir={run_dir}"] + extra
    start = time.time()
    result = loop.train(config.load(args), echo=lambda *_: None)
    records = read_metrics(result.run_dir)
    final = {r["seed"]: r["eval/return"] for r in records if r["step"] == result.steps and r.get("eval/return")}
    print(f"{algo} {' '.join(extra)}: final eval return per seed {final}, mean"
          f" {sum(final.values()) / len(final):.1f}, {time.time() - start:.0f} s")
    shutil.rmtree(run_dir.parent, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
