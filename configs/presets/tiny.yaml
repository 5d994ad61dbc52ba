# The smallest shapes that still exercise every code path: used by the tests.
env:
  num_envs: 2
model:
  size: tiny
  latent_dim: 16
  enc_dim: 16
  num_enc_layers: 1
  mlp_dim: 16
  num_q: 2
  num_bins: 11
  simnorm_dim: 4
planner:
  horizon: 2
  num_samples: 16
  iterations: 2
  extra_iterations_large_action: 0
  num_elites: 4
  num_pi_trajs: 2
  # bf16 matmuls are slower on a CPU (preset=cpu: 25.9 against 21.9 ms per env step).
  plan_matmul_dtype: float32
gating:
  n_bc: 4
  n_reg: 4
agent:
  # Decentralized MPPI: half of the planner's policy trajectories and elites per branch.
  branch_pi_trajs: 1
  branch_elites: 2
  reanalyze_batch: 2
replay:
  capacity: 1000
  batch_size: 8
train:
  steps: 200
  eval_every: 100
  eval_episodes: 1
logging:
  log_every: 50
  progress: false
