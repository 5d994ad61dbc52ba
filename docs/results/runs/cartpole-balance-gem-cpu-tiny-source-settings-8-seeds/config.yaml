env:
  task: cartpole-balance
  num_envs: 4
  episode_length: null
  action_repeat: null
model:
  size: tiny
  latent_dim: 64
  enc_dim: 64
  num_enc_layers: 2
  mlp_dim: 64
  num_q: 2
  num_bins: 101
  vmin: -10.0
  vmax: 10.0
  simnorm_dim: 8
  dropout: 0.01
  log_std_min: -3.0
  log_std_max: 1.0
  pi_s_log_std_min: null
  matmul_dtype: float32
  termination: null
planner:
  horizon: 3
  num_samples: 64
  iterations: 3
  extra_iterations_large_action: 0
  num_elites: 8
  num_pi_trajs: 4
  min_std: 0.05
  max_std: 2.0
  temperature: 0.5
  unroll_iterations: false
  plan_matmul_dtype: float32
replay:
  capacity: 20000
  batch_size: 64
optim:
  lr: 0.0003
  enc_lr_scale: 0.3
  grad_clip_norm: 20.0
  policy_adam_eps: 1.0e-05
  tau: 0.01
  rho: 0.5
  consistency_coef: 20.0
  reward_coef: 0.1
  value_coef: 0.1
  termination_coef: 1.0
  entropy_coef: 0.0001
  entropy_tanh_jacobian: false
  discount: 0.99
  discount_min: 0.95
  discount_max: 0.995
  bootstrap_terminations: false
agent:
  sampling_policies:
  - s
  - bc
  pi_s_objective: kl_regularized
  kl_coef: 0.16
  kl_reduction: sum
  bc_divergence: reverse
  reg_coef: 1.0
  bc_coef: 1.0
  bc_entropy_coef: 0.0
  bc_kl_scale: false
  branch_pi_trajs: 4
  branch_elites: 8
  plan_target: mean
  reanalyze_interval: 0
  reanalyze_batch: 20
  reanalyze_log_std_min: null
  reanalyze_log_std_max: null
gating:
  gate_bc: true
  gate_reg: true
  n_bc: 16
  n_reg: 16
  bc_lambda: null
  shared_latent_q: true
train:
  algo: gem
  steps: 8000
  seed: 0
  seeds: 8
  devices: null
  utd: 1.0
  seed_steps: 1000
  pretrain_policies: false
  eval_every: 8000
  eval_episodes: 8
logging:
  run_dir: /tmp/exp/cal8
  log_every: 1000
  progress: false
  record: false
checkpoint:
  checkpoint_every: 100000
  keep: 3
  save_replay: true
preset: cpu
