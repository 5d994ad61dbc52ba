# A tiny model and planner that train a small task in minutes on a CPU.
env:
  num_envs: 4
model:
  size: tiny
  latent_dim: 64
  enc_dim: 64
  mlp_dim: 64
  simnorm_dim: 8
planner:
  num_samples: 64
  iterations: 3
  extra_iterations_large_action: 0
  num_elites: 8
  num_pi_trajs: 4
replay:
  capacity: 100000
  batch_size: 64
logging:
  log_every: 500
