"""``gem-mjx report RUN_DIR ...``: how the field reports results, from run dirs.

Per task: the interquartile mean (IQM: the mean of the middle 50% of seeds, as rliable and
the paper compute it, ``scipy.stats.trim_mean(x, 0.25)``) of each seed's final evaluation
return, with a 95% percentile bootstrap confidence interval over seeds. Aggregate, per
algorithm: the IQM of all its (task, seed) scores with a *stratified* bootstrap CI (seeds
resampled within each task), over every task except reach ones, whose return range differs
(the paper does the same). Bootstrap: ``scipy.stats.bootstrap`` (several samples are
resampled independently: that is the stratification). Run dirs of one algorithm whose configs
differ in a setting that changes learning are kept apart, each labelled with its values of
the differing settings (:func:`label_runs`), so that a lever's check reads as two rows.
Between every two labels: rliable's probability of improvement P(X > Y) over their common
tasks, with a stratified bootstrap CI (:func:`probability_of_improvement`).

With ``reference=FILE.json`` (published curves, ``{"source": ..., METHOD: {TASK: {STEP:
RETURN}}}``, e.g. ``{"source": "TD-MPC2's released DMC curves", "tdmpc2": {"cartpole-swingup":
{"100000": 839.4}}}``), each row also gives every method's published return
at the row's env steps (linear interpolation between the file's steps, none outside them)
and the learning curves draw the published curves dashed. A task matches a file key by name,
or for ``h1hand-<task>`` by ``<task>`` with ``-`` as ``_`` (HumanoidBench's names).

Writes ``report.md``, ``learning_curves.png`` (IQM of evaluation returns over env steps with
a 95% CI band, one line per run dir, one panel per task) and, when any run logged gate
rates (GEM variants), ``gate_rates.png``; report.md ends with each task's training
diagnostics (:mod:`gem_mjx.host.diagnostics`). This module owns the statistics and the tables;
the figures are drawn by :mod:`viz.plots` (imported when ``report`` runs: only ``viz/``
imports matplotlib). Run dirs are read through :func:`gem_mjx.host.run_dir.read_metrics`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml
from scipy import stats

from gem_mjx import config
from gem_mjx.config import ConfigError
from gem_mjx.host import diagnostics, value_range
from gem_mjx.host.run_dir import read_metrics

CONFIDENCE = 0.95
RESAMPLES = 2000
# Config keys that do not change what a run learns: run dirs of one algorithm and task that
# differ only in these pool their seeds; any other difference keeps them apart (labels).
BOOKKEEPING_SECTIONS = ("logging", "checkpoint")
BOOKKEEPING_KEYS = ("env.task", "train.algo", "train.seed", "train.seeds", "train.steps", "train.devices",
                    "train.eval_every", "train.eval_episodes", "preset")


@dataclasses.dataclass
class Run:
    """One run dir's evaluation returns (``[seeds, evaluations]``, NaN where missing)."""

    path: Path
    algo: str
    task: str
    seeds: list[int]
    eval_steps: np.ndarray  # int[T]
    eval_returns: np.ndarray  # float[S, T]
    frozen: set[int]  # seeds that went non-finite
    gate_rates: dict[str, tuple[np.ndarray, np.ndarray]]  # "bc"/"reg" -> (steps int[G], rates float[S, G])
    settings: dict[str, object] = dataclasses.field(default_factory=dict)  # "section.key" -> value, bookkeeping left out
    config: dict = dataclasses.field(default_factory=dict, repr=False)  # config.yaml as read, once
    records: list[dict] = dataclasses.field(default_factory=list, repr=False)  # metrics.jsonl as read, once
    label: str = ""  # the algorithm, with the settings that set this run apart from its others (label_runs)

    def __post_init__(self):
        self.label = self.label or self.algo

    @property
    def final_returns(self) -> np.ndarray:
        """Each seed's last evaluation return (float[S]; NaN if it never evaluated)."""
        return self.returns_at(None)[0]

    def returns_at(self, step: int | None) -> tuple[np.ndarray, int]:
        """Each seed's return at its last evaluation at or before ``step`` (None: its last),
        float[S] with NaN where there is none, and the latest env step among those used."""
        out, used = np.full(len(self.seeds), np.nan), []
        for i, row in enumerate(self.eval_returns):
            done = np.flatnonzero(np.isfinite(row) & (self.eval_steps <= (step if step is not None else np.inf)))
            if done.size:
                out[i] = row[done[-1]]
                used.append(int(self.eval_steps[done[-1]]))
        return out, max(used, default=0)


def load_run(path: str | Path) -> Run:
    """The evaluation returns, gate rates and frozen seeds of one run dir, which is read here
    once: the diagnostics and the value-range check take its config and records from the Run."""
    path = Path(path)
    metrics, config = path / "metrics.jsonl", path / "config.yaml"
    if not path.is_dir():
        raise ConfigError(f"run dir {path} does not exist")
    if not metrics.is_file() or not config.is_file():
        raise ConfigError(f"{path} is not a run dir: it needs metrics.jsonl and config.yaml (written by gem-mjx train)")
    cfg = yaml.safe_load(config.read_text()) or {}
    algo, task = cfg.get("train", {}).get("algo", "?"), cfg.get("env", {}).get("task", "?")
    records = read_metrics(path, strict=True)
    seeds = sorted({r["seed"] for r in records})
    index = {s: i for i, s in enumerate(seeds)}

    def table(key):
        rows = [r for r in records if r.get(key) is not None]
        steps = np.array(sorted({r["step"] for r in rows}), dtype=np.int64)
        column = {int(s): j for j, s in enumerate(steps)}
        values = np.full((len(seeds), len(steps)), np.nan)
        for r in rows:  # a later record of the same (seed, step) wins
            values[index[r["seed"]], column[r["step"]]] = r[key]
        return steps, values

    eval_steps, eval_returns = table("eval/return")
    if eval_steps.size == 0:
        raise ConfigError(f"{metrics} holds no evaluation returns yet (eval/return)")
    gate_rates = {}
    gating = cfg.get("gating") or {}
    for role in ("bc", "reg"):
        if gating.get(f"gate_{role}", True) is False:
            continue  # an ungated variant logs a rate of 1 (every target kept): not a gate to plot
        steps, values = table(f"gate/{role}_rate")
        if steps.size:
            gate_rates[role] = (steps, values)
    frozen = {r["seed"] for r in records if r.get("frozen")}
    return Run(path, algo, task, seeds, eval_steps, eval_returns, frozen, gate_rates, learning_settings(cfg),
               config=cfg, records=records)


def learning_settings(cfg: dict) -> dict[str, object]:
    """A config.yaml's settings as ``{"section.key": value}``, without the bookkeeping ones.
    A field that a config written before it existed lacks takes its dataclass default, which
    is what that run ran (a new field's default keeps the old behaviour)."""
    defaults = config.to_dict(config.Config())
    merged = {section: {**values, **(cfg.get(section) or {})} if isinstance(values, dict) else cfg.get(section, values)
              for section, values in defaults.items()}
    merged.update({k: v for k, v in cfg.items() if k not in merged})
    flat = {}
    for section, values in merged.items():
        if section in BOOKKEEPING_SECTIONS:
            continue
        for key, value in (values.items() if isinstance(values, dict) else [(None, values)]):
            name = section if key is None else f"{section}.{key}"
            if name not in BOOKKEEPING_KEYS:
                flat[name] = value
    return flat


def label_runs(runs: list[Run]) -> None:
    """Label each run with its algorithm and, where run dirs of that algorithm differ in a
    setting, that setting's value (e.g. ``gem num_envs=64``), so that they are neither pooled
    nor drawn as one method. A setting a run's config lacks counts as different."""
    for algo in {r.algo for r in runs}:
        members = [r for r in runs if r.algo == algo]
        names = sorted({k for r in members for k in r.settings})
        differing = [k for k in names if len({repr(r.settings.get(k, "<unset>")) for r in members}) > 1]
        leaves = [k.split(".")[-1] for k in differing]
        for run in members:
            parts = [f"{leaf if leaves.count(leaf) == 1 else key}={run.settings.get(key, '<unset>')}"
                     for key, leaf in zip(differing, leaves)]
            run.label = " ".join([algo, *parts])


Reference = dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]  # method -> task key -> (steps, returns)


def load_reference(path: str | Path) -> tuple[str, Reference]:
    """A published-curves file: its source line and each method's (steps, returns) per task."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"reference file {path} does not exist") from None
    except json.JSONDecodeError as error:
        raise ConfigError(f"reference file {path} is not valid JSON ({error.msg}, line {error.lineno})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"reference file {path} must be a JSON object {{METHOD: {{TASK: {{STEP: RETURN}}}}}}")
    methods: Reference = {}
    for method, tasks in raw.items():
        if method == "source":
            continue
        try:
            methods[method] = {
                task: (np.array([int(k) for k in curve_], np.int64), np.array(list(curve_.values()), np.float64))
                for task, curve_ in tasks.items()}
        except (AttributeError, TypeError, ValueError):
            raise ConfigError(f"reference file {path}: '{method}' must map TASK to {{STEP: RETURN}}"
                              " with integer steps and numeric returns") from None
        for steps, _ in methods[method].values():
            if np.any(np.diff(steps) <= 0):
                raise ConfigError(f"reference file {path}: '{method}' has steps that do not increase")
    return str(raw.get("source", path.name)), methods


def reference_key(task: str, tasks) -> str | None:
    """The reference file's name for our ``task`` (see the module docstring), or None."""
    if task in tasks:
        return task
    if task.startswith("h1hand-") and (short := task[len("h1hand-"):].replace("-", "_")) in tasks:
        return short
    return None


def published_at(reference: Reference, task: str, step: int) -> dict[str, float]:
    """Each method's published return for ``task`` at ``step`` (interpolated; methods whose
    curve lacks the task or does not span the step are left out)."""
    out = {}
    for method, tasks in reference.items():
        key = reference_key(task, tasks)
        if key is not None:
            steps, values = tasks[key]
            if steps[0] <= step <= steps[-1]:
                out[method] = float(np.interp(step, steps, values))
    return out


def iqm(scores, axis=None) -> np.ndarray:
    return stats.trim_mean(scores, 0.25, axis=axis)


def stratified_bootstrap(samples: list[np.ndarray], statistic, seed: int = 0) -> tuple[float, float, float]:
    """``statistic(*samples)`` and its percentile bootstrap CI, each sample resampled on its
    own (stratified). A sample of one score stays as it is (there is nothing to resample,
    and ``scipy.stats.bootstrap`` refuses it); with no larger sample the CI is the point.
    ``statistic`` takes the samples as arrays whose last axis is the scores."""
    samples = [np.asarray(s, np.float64) for s in samples]
    point = float(statistic(*samples))
    varied = [i for i, s in enumerate(samples) if s.size > 1]
    if not varied:
        return point, point, point

    def with_fixed(*resampled, axis=-1):
        batch = resampled[0].shape[:-1]
        full = [np.broadcast_to(s, batch + s.shape) for s in samples]
        for i, r in zip(varied, resampled):
            full[i] = r
        return statistic(*full)

    result = stats.bootstrap(tuple(samples[i] for i in varied), with_fixed, n_resamples=RESAMPLES,
                             confidence_level=CONFIDENCE, method="percentile", vectorized=True,
                             random_state=np.random.default_rng(seed))
    return point, float(result.confidence_interval.low), float(result.confidence_interval.high)


def iqm_with_ci(samples: list[np.ndarray], seed: int = 0) -> tuple[float, float, float]:
    """IQM of the pooled ``samples`` and its percentile bootstrap CI, resampling each sample
    (task) on its own: a stratified bootstrap. With one score per sample the CI is the point."""
    samples = [s for s in samples if len(s)]
    return stratified_bootstrap(samples, lambda *xs: iqm(np.concatenate(xs, axis=-1), axis=-1), seed)


def curve(values: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over seeds and its 95% CI at every column of ``values`` ``[S, T]`` (NaNs ignored)."""
    points, lows, highs = (np.full(values.shape[1], np.nan) for _ in range(3))
    for t in range(values.shape[1]):
        column = values[:, t][np.isfinite(values[:, t])]
        if column.size:
            points[t], lows[t], highs[t] = iqm_with_ci([column], seed)
    return points, lows, highs


@dataclasses.dataclass
class Row:
    algo: str
    task: str
    seeds: int
    frozen: int
    step: int
    iqm: float
    low: float
    high: float
    published: dict[str, float] = dataclasses.field(default_factory=dict)

    def cells(self) -> list[str]:
        return [self.algo, self.task, str(self.seeds), str(self.frozen), f"{self.step:,}",
                f"{self.iqm:.1f}", f"[{self.low:.1f}, {self.high:.1f}]"]


HEADER = ["algo", "task", "seeds", "frozen", "env steps", "IQM", "95% CI"]


def final_scores(runs: list[Run], at: int | None = None) -> dict[tuple[str, str], tuple[np.ndarray, int, list[Run]]]:
    """(label, task) -> (each seed's last evaluation return at or before ``at`` (its last when
    None), finite ones only; the earliest env step among them; the run dirs), run dirs of one
    label and task pooled (:func:`label_runs`); groups without a score left out."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.label, run.task), []).append(run)
    scores = {}
    for key, members in sorted(groups.items()):
        final, step = pooled_returns_at(members, at)
        if final.size:
            scores[key] = (final, step, members)
    return scores


def pooled_returns_at(members: list[Run], at: int | None) -> tuple[np.ndarray, int]:
    """The finite returns of every seed of ``members`` at its last evaluation at or before
    ``at`` (None: its last), pooled, and the earliest env step among the run dirs' latest."""
    scored = [r.returns_at(at) for r in members]
    final = np.concatenate([returns for returns, _ in scored])
    return final[np.isfinite(final)], min(used for _, used in scored)


def summarize(scores: dict, exclude: tuple[str, ...] = ("reach",)) -> tuple[list[Row], list[Row]]:
    """Per-(label, task) rows of :func:`final_scores`' ``scores`` (run dirs of the same
    algorithm, settings and task pool their seeds: :func:`label_runs`) and per-label aggregate
    rows over tasks whose name does not end in one of ``exclude``."""
    per_task, by_label = [], {}
    for (algo, task), (final, step, members) in scores.items():
        point, low, high = iqm_with_ci([final])
        per_task.append(Row(algo, task, final.size, sum(len(r.frozen) for r in members), step, point, low, high))
        if not task.split("-")[-1] in exclude:
            by_label.setdefault(algo, []).append((task, final, step))
    aggregate = []
    for algo, items in sorted(by_label.items()):
        point, low, high = iqm_with_ci([final for _, final, _ in items])
        frozen = sum(r.frozen for r in per_task if r.algo == algo)
        aggregate.append(Row(algo, f"{len(items)} tasks", sum(f.size for _, f, _ in items), frozen,
                             min(s for _, _, s in items), point, low, high))
    return per_task, aggregate


def probability_of_improvement(x: list[np.ndarray], y: list[np.ndarray], seed: int = 0) -> tuple[float, float, float]:
    """P(X > Y) as rliable defines it: per task the probability that a seed of X scores above a
    seed of Y (ties count half; the Mann-Whitney U over n * m), averaged over the tasks
    (``x[t]``, ``y[t]``: task t's scores), with a 95% percentile bootstrap CI that resamples
    each algorithm's seeds within each task (stratified; :func:`stratified_bootstrap`)."""
    def statistic(*samples):
        per_task = []
        for xs, ys in zip(samples[0::2], samples[1::2]):
            diff = xs[..., :, None] - ys[..., None, :]
            per_task.append(((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-2, -1)))
        return np.mean(per_task, axis=0)

    return stratified_bootstrap([v for pair in zip(x, y) for v in pair], statistic, seed)


def improvement_table(scores: dict, labels: list[str]) -> list[str]:
    """A markdown table of P(X > Y) [95% CI] for every pair of ``labels`` (in their order) over
    the tasks both have :func:`final_scores` on; empty with fewer than two labels. Where the two
    scored a task at different env steps (one run stopped earlier), both are scored at the
    earlier one, so that a pair never compares seeds at unequal training budgets."""
    lines = []
    for i, first in enumerate(labels):
        for second in labels[i + 1:]:
            tasks = sorted({t for (label, t) in scores if label == first} & {t for (label, t) in scores if label == second})
            xs, ys, notes = [], [], []
            for task in tasks:
                x, y, common = _scores_at_common_step(scores[first, task], scores[second, task])
                if x.size and y.size:
                    xs.append(x), ys.append(y)
                    same = common == scores[first, task][1] == scores[second, task][1]
                    notes.append(f"{task} {x.size} / {y.size}" + ("" if same else f" at {common:,}"))
            if not xs:
                continue
            point, low, high = probability_of_improvement(xs, ys)
            lines.append(f"| {first} | {second} | {'; '.join(notes)} | {point:.2f} | [{low:.2f}, {high:.2f}] |")
    if not lines:
        return []
    return ["| X | Y | tasks: seeds of X / Y | P(X > Y) | 95% CI |", "|---|---|---|---|---|", *lines]


def _scores_at_common_step(x: tuple, y: tuple) -> tuple[np.ndarray, np.ndarray, int]:
    """Two :func:`final_scores` entries of one task rescored at the earlier of their env steps
    (each seed's last evaluation at or before it), and that step."""
    common = min(x[1], y[1])
    rescored = [final if step == common else pooled_returns_at(members, common)[0] for final, step, members in (x, y)]
    return rescored[0], rescored[1], common


def markdown_table(rows: list[Row], published: list[str] = ()) -> str:
    """The rows as a markdown table, with a column per ``published`` method (blank where the
    reference has no figure for the row)."""
    header = HEADER + [f"published {m}" for m in published]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        extra = [f"{r.published[m]:.1f}" if m in r.published else "" for m in published]
        lines.append("| " + " | ".join(r.cells() + extra) + " |")
    return "\n".join(lines)


def over_training(runs: list[Run], reference: Reference) -> list[str]:
    """Per task, a markdown table of each label's IQM [95% CI] at every env step its runs
    evaluated at (the seeds of its run dirs pooled; blank where none evaluated there), then a
    row per published method interpolated at those steps."""
    text = []
    for task in sorted({r.task for r in runs}):
        members = [r for r in runs if r.task == task]
        steps = sorted({int(s) for r in members for s in r.eval_steps})
        rows = []
        for label in dict.fromkeys(r.label for r in members):
            cells = []
            for step in steps:
                scores = np.concatenate([r.eval_returns[:, list(r.eval_steps).index(step)] for r in members
                                         if r.label == label and step in r.eval_steps] or [np.empty(0)])
                scores = scores[np.isfinite(scores)]
                if scores.size:
                    point, low, high = iqm_with_ci([scores])
                    cells.append(f"{point:.1f} [{low:.1f}, {high:.1f}]")
                else:
                    cells.append("")
            rows.append([label] + cells)
        for method in reference:
            values = [published_at(reference, task, step).get(method) for step in steps]
            if any(v is not None for v in values):
                rows.append([f"published {method}"] + ["" if v is None else f"{v:.1f}" for v in values])
        header = ["algo"] + [f"{step:,}" for step in steps]
        text += [f"### {task}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                 *("| " + " | ".join(row) + " |" for row in rows), ""]
    return text


def learning_series(runs: list[Run]) -> list:
    """Each run's evaluation-return IQM and CI over env steps, as the figure's series."""
    from viz.plots import Series

    return [Series(str(r.path), r.task, r.algo, r.label, f"{r.label} ({r.path.name})", r.eval_steps, *curve(r.eval_returns))
            for r in runs]


def gate_series(runs: list[Run]) -> list:
    """Each gated run's bc (solid) and reg (dashed) gate pass rates, IQM and CI over seeds."""
    from viz.plots import Series

    series = []
    for r in runs:
        for role, style in (("bc", "-"), ("reg", "--")):
            if role in r.gate_rates:
                steps, rates = r.gate_rates[role]
                series.append(Series(str(r.path), r.task, r.algo, r.label, f"{role} gate, {r.path.name}", steps,
                                     *curve(rates), style=style))
    return series


def published_by_task(reference: Reference, tasks: list[str]) -> dict:
    """method -> task -> (steps, returns) of the published curves that match ``tasks``."""
    out: dict = {}
    for method, curves in reference.items():
        for task in tasks:
            key = reference_key(task, curves)
            if key is not None:
                out.setdefault(method, {})[task] = curves[key]
    return out


def report(run_dirs: list[str | Path], out: str | Path = "report", exclude=("reach",), echo=print,
           reference: str | Path | None = None, at: int | None = None) -> dict:
    """Write the report of ``run_dirs`` into ``out``; return its parts."""
    if not run_dirs:
        raise ConfigError("report needs at least one RUN_DIR")
    runs = [load_run(d) for d in run_dirs]
    label_runs(runs)
    source, curves_ref = load_reference(reference) if reference is not None else ("", {})
    if at is not None and at <= 0:
        raise ConfigError(f"at must be a positive number of env steps, got {at}")
    scores = final_scores(runs, at)
    per_task, aggregate = summarize(scores, tuple(exclude))
    if at is not None and not per_task:
        raise ConfigError(f"no run evaluated at or before env step {at}: the first evaluations are at "
                          + ", ".join(sorted({f"{int(r.eval_steps[0]):,}" for r in runs})))
    for row in per_task:
        row.published = published_at(curves_ref, row.task, row.step)
    methods = [m for m in curves_ref if any(m in r.published for r in per_task)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    curves, gates = _draw_figures(runs, curves_ref, out)
    excluded = ", ".join(exclude) if exclude else "none"
    text = _results_text(runs, per_task, aggregate, methods, at, excluded, source, reference)
    improvement = improvement_table(scores, list(dict.fromkeys(r.label for r in runs)))
    text += _improvement_text(improvement)
    text += _training_text(runs, curves_ref, curves, gates)
    (out / "report.md").write_text("\n".join(text))
    _echo_tables(echo, per_task, methods, aggregate, excluded, improvement)
    echo(f"wrote {out / 'report.md'}, {curves}" + (f", {gates}" if gates else ""))
    return {"runs": runs, "per_task": per_task, "aggregate": aggregate, "curves": curves, "gates": gates}


def _draw_figures(runs: list[Run], curves_ref: Reference, out: Path) -> tuple[Path, Path | None]:
    """``learning_curves.png`` and, if any run logged gate rates, ``gate_rates.png`` in ``out``."""
    from viz import plots  # matplotlib: only viz imports it

    curves = plots.plot_learning_curves(learning_series(runs), out / "learning_curves.png",
                                        published_by_task(curves_ref, sorted({r.task for r in runs})))
    gates = plots.plot_gate_rates(gate_series(runs), out / "gate_rates.png")
    return curves, gates


def _results_text(runs: list[Run], per_task, aggregate, methods: list[str], at: int | None, excluded: str,
                  source: str, reference) -> list[str]:
    """report.md's title, what was scored, the per-task table and the aggregate one."""
    return [
        "# Results", "",
        ("Final evaluation return per seed" if at is None else
         f"Each seed's last evaluation return at or before env step {at:,}")
        + f"; IQM with {CONFIDENCE:.0%} percentile bootstrap CI ({RESAMPLES} resamples). Run dirs: "
        + ", ".join(f"`{r.path}`" for r in runs), "",
        "## Per task", "", markdown_table(per_task, methods), "",
        *([f"Published: {source} (`{reference}`), interpolated at each row's env steps.", ""]
          if reference else []),
        f"## Aggregate (stratified bootstrap over tasks; excluded: {excluded})", "", markdown_table(aggregate), "",
    ]


def _improvement_text(improvement: list[str]) -> list[str]:
    """report.md's probability-of-improvement section (none without two labels)."""
    if not improvement:
        return []
    return ["## Probability of improvement", "",
            "P(X > Y): the probability that a seed of X scores above a seed of Y on a task (ties count"
            " half), averaged over the tasks both ran (every task: the measure does not depend on a"
            " task's return scale), with a stratified bootstrap 95% CI; the same scores as above, except"
            " where a pair's runs ended at different env steps: then both at the earlier (named).", "",
            *improvement, ""]


def _training_text(runs: list[Run], curves_ref: Reference, curves: Path, gates: Path | None) -> list[str]:
    """report.md's sections over training: the IQM table per env step, the figures, the
    diagnostics and the value-range check."""
    text = [
        "## Over training", "",
        "IQM [95% CI] of the evaluation return at each env step the runs evaluated at (env steps per"
        " seed as columns); published returns interpolated at the same steps.", "",
        *over_training(runs, curves_ref),
        "## Learning curves", "", f"![learning curves]({curves.name})", "",
    ]
    if gates is not None:
        text += ["## Gate pass rates", "", f"![gate rates]({gates.name})", ""]
    text += diagnostics.section(runs)
    text += value_range.section(runs)
    return text


def _echo_tables(echo, per_task, methods: list[str], aggregate, excluded: str, improvement: list[str]) -> None:
    """The report's tables on the terminal."""
    echo(markdown_table(per_task, methods))
    if aggregate:
        echo(f"aggregate (excluded: {excluded}):")
        echo(markdown_table(aggregate))
    if improvement:
        echo("probability of improvement:")
        echo("\n".join(improvement))
