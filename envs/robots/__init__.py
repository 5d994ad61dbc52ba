"""Robot and scene models for the HumanoidBench tasks, built in code with ``mujoco.MjSpec``."""
