"""Recordings and plots: the only package that imports rerun and matplotlib, lazily.

    rollout     evaluation episodes played on device into arrays (and .npz files)
    record      ``gem-mjx record`` and ``logging.record``: those episodes as a .rrd (or .npz)
    rerun_log   the Rerun entity tree of a rollout and of the training curves
    plots       the figures of ``gem-mjx report`` (matplotlib)

Every module imports without rerun-sdk and matplotlib: they are imported where a recording
or a figure is written, so training never needs them.
"""
