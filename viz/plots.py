"""The figures of ``gem-mjx report``, drawn with matplotlib (headless: PNG files only).

``learning_curves.png``: IQM of evaluation returns over env steps with a 95% CI band, one
line per run dir, one panel per task, published curves dashed; ``gate_rates.png``: the GEM
variants' gate pass rates the same way. Each algorithm keeps its color across figures, and a
published curve takes the color of the algorithm it names. The statistics come from :mod:`gem_mjx.host.report`;
matplotlib is imported only when a figure is drawn (only ``viz/`` imports it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gem_mjx.host.report import Reference, Run, curve, reference_key


def _panels(tasks: list[str]):
    """A figure with a panel per task (up to 3 a row): pyplot, the figure, task -> axes."""
    import matplotlib

    matplotlib.use("Agg")  # headless: files only
    import matplotlib.pyplot as plt

    cols = min(3, len(tasks))
    rows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(tasks):]:
        ax.set_visible(False)
    return plt, fig, dict(zip(tasks, axes.flat))


def _env_steps_label(steps: float, _position=None) -> str:
    """A tick label short enough not to run into its neighbours: 0, 50k, 1.5M."""
    if abs(steps) >= 1e6:
        return f"{steps / 1e6:g}M"
    return f"{steps / 1e3:g}k" if steps else "0"


def _label_env_steps(ax) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(_env_steps_label))


# One color per algorithm in every figure, and a published curve in its algorithm's color
# (dashed), so that figures of different tasks and reports read alike.
_ALGO_COLORS = {"gem": "C0", "tdmpc2": "C1", "bmpc": "C2", "pompc_lr": "C3", "pompc": "C4",
                "gem_no_gpd": "C5", "gem_only_pi_bc": "C6", "gem_only_pi_s": "C8"}
_SPARE_COLORS = ("C9", "C7", "tab:olive", "tab:cyan", "k")


def _algo_key(name: str) -> str:
    """'TD-MPC2' -> 'tdmpc2', 'PO-MPC' -> 'pompc': a published method's name as an algo."""
    return "".join(ch for ch in name.lower() if ch.isalnum() or ch == "_")


def run_colors(runs: list[Run]) -> dict[Path, str]:
    """Run dir -> color: its algorithm's, except that a second run of an algorithm in one
    task's panel (other settings) takes a color no algorithm has, while one is left. Which run
    keeps the algorithm's color follows the labels, not the order of the run dirs."""
    colors: dict[Path, str] = {}
    for task in sorted({r.task for r in runs}):
        panel = sorted((r for r in runs if r.task == task), key=lambda r: (r.label, str(r.path)))
        taken = {_ALGO_COLORS[r.algo] for r in panel if r.algo in _ALGO_COLORS}
        # Colors of no algorithm first: a published curve may take any algorithm's.
        spare = [c for c in (*_SPARE_COLORS, *_ALGO_COLORS.values()) if c not in taken]
        used: set[str] = set()
        for run in panel:
            color = _ALGO_COLORS.get(run.algo)
            if color is None or color in used:
                color = spare.pop(0) if spare else "k"
            used.add(color)
            colors[run.path] = color
    return colors


def reference_color(method: str) -> str:
    """A published method's color: that of the algorithm it names, else a spare one."""
    return _ALGO_COLORS.get(_algo_key(method), "darkgoldenrod")


def published_span(steps: np.ndarray, values: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray]:
    """The part of a published curve that the runs span (curves go to 1M steps, runs often to
    100k): its points up to ``last`` and the curve interpolated at ``last``, as the report's
    tables read it; where the runs end before the curve starts, its first point alone, so that
    the figure still shows where it begins."""
    if last < steps[0]:
        return steps[:1], values[:1]
    if last >= steps[-1]:
        return steps, values
    keep = steps < last
    return np.r_[steps[keep], last], np.r_[values[keep], np.interp(last, steps, values)]


def plot_learning_curves(runs: list[Run], path: Path, reference: Reference | None = None) -> Path:
    """Each run's evaluation-return IQM and 95% CI over env steps, with ``reference``'s
    published curves dashed where a task matches; written to ``path``."""
    tasks = sorted({r.task for r in runs})
    plt, fig, axes = _panels(tasks)
    colors = run_colors(runs)
    for run in runs:
        point, low, high = curve(run.eval_returns)
        ax = axes[run.task]
        ax.plot(run.eval_steps, point, color=colors[run.path], label=f"{run.label} ({run.path.name})")
        ax.fill_between(run.eval_steps, low, high, color=colors[run.path], alpha=0.25)
    for method, curves in (reference or {}).items():
        for task, ax in axes.items():
            key = reference_key(task, curves)
            if key is not None:
                last = max(int(r.eval_steps[-1]) for r in runs if r.task == task)
                steps, values = published_span(*curves[key], last)
                ax.plot(steps, values, "o--", markersize=3, linewidth=1, color=reference_color(method),
                        label=f"published {method}")
    for task, ax in axes.items():
        ax.set(title=task, xlabel="env steps", ylabel="eval return (IQM, 95% CI)")
        _label_env_steps(ax)
        # Below the axes: labels with a run's settings are longer than a panel is wide.
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35))  # clear of the axis label
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_gate_rates(runs: list[Run], path: Path) -> Path | None:
    """The bc and reg gate pass rates (IQM over seeds, 95% CI) of the runs that logged them,
    written to ``path``; None (no file) when none did."""
    gated = [r for r in runs if r.gate_rates]
    if not gated:
        return None
    plt, fig, axes = _panels(sorted({r.task for r in gated}))
    colors = run_colors(gated)
    for run in gated:
        ax = axes[run.task]
        color = colors[run.path]
        for role, style in (("bc", "-"), ("reg", "--")):
            if role in run.gate_rates:
                steps, rates = run.gate_rates[role]
                point, low, high = curve(rates)
                ax.plot(steps, point, style, color=color, label=f"{role} gate, {run.path.name}")
                ax.fill_between(steps, low, high, color=color, alpha=0.2)
    for task, ax in axes.items():
        ax.set(title=task, xlabel="env steps", ylabel="gate pass rate (IQM over seeds)", ylim=(0, 1))
        _label_env_steps(ax)
        # Below the axes: labels with a run's settings are longer than a panel is wide.
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35))  # clear of the axis label
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
