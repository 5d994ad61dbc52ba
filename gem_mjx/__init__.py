"""gem-mjx: GEM-MPC and planning-based model-based RL baselines on MuJoCo MJX.

The modules of this package are the algorithm (world model, agent, losses, planner, the
jitted training chunk in ``train``), its config (``config``) and the command line (``cli``);
``gem_mjx.host`` is the job around the jitted algorithm (run dirs, resources, checkpoints,
the chunk loop, benchmarks, reports). Subpackages are imported lazily by the CLI:
`import gem_mjx` does not import JAX.
"""

__version__ = "0.1.0"
