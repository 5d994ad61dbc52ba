# A tiny model and planner that learn cartpole-swingup in minutes on a 2-core CPU.
env:
  task: cartpole-swingup
  num_envs: 4
model:
  size: tiny
  latent_dim: 64
  enc_dim: 64
  mlp_dim: 64
  simnorm_dim: 8
  num_q: 2
planner:
  num_samples: 64
  iterations: 3
  extra_iterations_large_action: 0
  num_elites: 8
  num_pi_trajs: 4
  # bf16 matmuls are slower on a CPU (preset=cpu: 25.9 against 21.9 ms per env step).
  plan_matmul_dtype: float32
agent:
  # Decentralized MPPI: each branch gets 32 of the 64 candidates, 4 from its policy, 8 elites.
  branch_pi_trajs: 4
  branch_elites: 8
replay:
  capacity: 100000
  batch_size: 64
train:
  steps: 30000
  seed_steps: 2000
  eval_every: 5000
  eval_episodes: 4
logging:
  log_every: 1000
