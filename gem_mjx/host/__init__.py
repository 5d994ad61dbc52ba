"""The host side of gem-mjx: the job around the jitted algorithm.

The algorithm modules of ``gem_mjx`` (``train``, ``agent``, ``world_model``, ...) build
pure, jitted functions; this subpackage owns everything that runs on the host around them:

    run_dir      the run-dir format: config.yaml, metrics.jsonl (its one writer and reader),
                 summary.json, resume configs
    resources    memory and disk estimates and checks before a job, peak memory after
    value_range  the range the rewards allow a value estimate; the logged ones that left it
    checkpoint   Orbax checkpoints of the train carry, for exact resume
    loop         the chunk loop of ``gem-mjx train``: evaluation, logging, checkpoints,
                 progress, Ctrl-C
    bench        ``gem-mjx bench``: steady-state throughput measurements
    report       ``gem-mjx report``: IQM tables with bootstrap CIs from run dirs
    recording    ``gem-mjx record`` and ``logging.record``: a run's agent from its checkpoint,
                 evaluation episodes played into arrays, handed to ``viz``

Nothing here imports matplotlib or rerun: plots and recordings are drawn and written by
``viz/``, which gets plain data (arrays, records, series) and imports nothing from ``gem_mjx``.
"""
