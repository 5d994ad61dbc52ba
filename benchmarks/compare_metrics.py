"""Compare two runs' metrics.jsonl record by record (seed, step): how many values are equal
bit for bit, and the largest relative difference of the rest. Timing fields are skipped.

    PYTHONPATH=$PWD python benchmarks/compare_metrics.py A/metrics.jsonl B/metrics.jsonl
"""

import json
import math
import sys

from gem_mjx.host.run_dir import TIMING_KEYS

SKIP = set(TIMING_KEYS)


def load(path):
    records = {}
    for line in open(path):
        record = json.loads(line)
        records[(record.get("seed"), record["step"], "eval/return" in record)] = record
    return records


def main(a_path, b_path):
    a, b = load(a_path), load(b_path)
    if sorted(a) != sorted(b):
        print(f"DIFFERENT RECORDS: {len(a)} vs {len(b)}; only in A {sorted(set(a) - set(b))[:5]},"
              f" only in B {sorted(set(b) - set(a))[:5]}")
    equal = differ = 0
    worst = (0.0, None)
    for key in sorted(set(a) & set(b)):
        for name, x in a[key].items():
            if name in SKIP or not isinstance(x, (int, float)) or isinstance(x, bool):
                continue
            y = b[key].get(name)
            if x == y or (isinstance(y, float) and math.isnan(x) and math.isnan(y)):
                equal += 1
                continue
            differ += 1
            rel = abs(x - y) / max(abs(x), abs(y), 1e-12) if y is not None else math.inf
            if rel > worst[0]:
                worst = (rel, (key, name, x, y))
    steps = sorted({k[1] for k in a})
    print(f"records {len(a)} (steps {steps[0]}..{steps[-1]}); values equal bit for bit: {equal},"
          f" different: {differ}; largest relative difference {worst[0]:.3g} at {worst[1]}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
