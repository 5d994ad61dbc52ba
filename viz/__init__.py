"""Recordings and plots: the only package that imports rerun and matplotlib, lazily.

    rollout     evaluation episodes as host arrays (``Rollout``), and their .npz files
    record      a rollout as a .rrd, or as an .npz where rerun-sdk is missing
    rerun_log   the Rerun entity tree of a rollout and of the training curves
    plots       the figures of ``gem-mjx report`` (matplotlib)

This package draws and writes files from plain data (numpy arrays, ``metrics.jsonl`` records,
series, a MuJoCo model) and imports nothing from ``gem_mjx``: the host side
(:mod:`gem_mjx.host.recording`, :mod:`gem_mjx.host.report`) plays the episodes and computes
the statistics, then calls it. Every module imports without rerun-sdk and matplotlib: they
are imported where a recording or a figure is written, so training never needs them.
"""
