# TD-MPC2: max-entropy policy maximizing Q, MPPI with policy-guided trajectories.
# The paper's external baseline (Fig. main results). Every other value is a TD-MPC2 default
# (gem_mjx/config.py); TD-MPC2 also updates its policy in the pretraining updates.
train:
  algo: tdmpc2
  pretrain_policies: true
model:
  log_std_min: -10.0
  log_std_max: 2.0
agent:
  sampling_policies: [s]
  pi_s_objective: max_entropy
