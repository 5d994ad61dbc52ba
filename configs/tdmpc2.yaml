# TD-MPC2: max-entropy policy maximizing Q, MPPI with policy-guided trajectories.
# Every other value is a TD-MPC2 default (gem_mjx/config.py).
train:
  algo: tdmpc2
