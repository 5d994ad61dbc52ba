"""gem-mjx: GEM-MPC and planning-based model-based RL baselines on MuJoCo MJX.

Subpackages are imported lazily by the CLI: `import gem_mjx` does not import JAX.
"""

__version__ = "0.1.0"
