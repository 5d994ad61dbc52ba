"""Stability metrics of a GEM-MPC run before and after the stability fixes, side by side.

    python benchmarks/stability_plot.py BEFORE/metrics.jsonl AFTER/metrics.jsonl OUT.png

Panels over env steps: the forward KL from the stored plans to pi_reg and pi_s's KL to
pi_reg (per action dimension: the run before summed them over the 61 dimensions, so its
values are divided by the action dimension here), the policies' gradient norms, Q_s at
pi_s's actions with Q_bc's TD target, and the evaluation return. Also prints a table of the
same numbers at a few steps, with a Monte Carlo estimate of the discounted return-to-go from
the training episodes (mean episode length and per-step reward of each log interval).
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def records(path):
    return [json.loads(line) for line in open(path)]


def series(recs, key, scale=1.0):
    pts = [(r["step"], r[key] * scale) for r in recs if isinstance(r.get(key), (int, float))]
    return np.array(pts).T if pts else np.zeros((2, 0))


def monte_carlo_q(record, discount, steps_per_record):
    """Discounted return-to-go from a uniformly drawn step of an episode of the interval's
    mean length, at the interval's mean per-step reward."""
    length = int(steps_per_record / max(record["train/episodes"], 1e-9))
    remaining = np.arange(1, max(length, 1) + 1)
    return float(np.mean(record["train/reward"] * (1 - discount**remaining) / (1 - discount)))


def main(before_path, after_path, out, action_dim=61, discount=0.995):
    before, after = records(before_path), records(after_path)
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.2))
    for recs, label, per_dim in ((before, "before", 1.0 / action_dim), (after, "after", 1.0)):
        for key, style in (("kl/reg_plan", "-"), ("kl/pi_s_reg", "--")):
            x, y = series(recs, key, per_dim)
            axes[0].semilogy(x, np.maximum(y, 1e-3), style, label=f"{label}: {key}")
        for key, style in (("grad_norm/pi", "-"), ("grad_norm/pi_s", "-"), ("grad_norm/pi_reg", "--"),
                           ("grad_norm/pi_bc", ":")):
            x, y = series(recs, key)
            if x.size:
                axes[1].semilogy(x, np.maximum(y, 1e-4), style, label=f"{label}: {key}")
        x, y = series(recs, "value/q")
        axes[2].plot(x, y, label=f"{label}: Q_s at pi_s (value/q)")
        x, y = series(recs, "value/td_target_bc")
        axes[2].plot(x, y, "--", label=f"{label}: Q_bc target")
        x, y = series(recs, "eval/return")
        axes[3].plot(x, y, "o-", label=label)
    steps = after[1]["step"] - after[0]["step"]
    mc = [(r["step"], monte_carlo_q(r, discount, steps)) for r in after if r.get("train/episodes")]
    axes[2].plot(*np.array(mc).T, ":", color="k", label="after: Monte Carlo return-to-go")
    axes[2].set_ylim(-200, 250)
    titles = ("KL per action dimension", "policy gradient norms (before clipping)", "Q values (rewards in [0, 1])",
              "evaluation return")
    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    print("| run | step | kl/reg_plan per dim | kl/pi_s_reg per dim | value/q | Q_bc target | MC return-to-go |")
    print("|---|---|---|---|---|---|---|")
    for recs, label, per_dim in ((before, "before", 1.0 / action_dim), (after, "after", 1.0)):
        by_step = {r["step"]: r for r in recs}
        for target in (20_000, 40_000, 45_000, 50_000, 60_000):
            step = min(by_step, key=lambda s: abs(s - target))
            r = by_step[step]
            row = [r.get("kl/reg_plan", 0) * per_dim, r.get("kl/pi_s_reg", 0) * per_dim, r.get("value/q"),
                   r.get("value/td_target_bc"), monte_carlo_q(r, discount, steps)]
            print(f"| {label} | {step} | " + " | ".join(f"{v:.3g}" for v in row) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:4])
