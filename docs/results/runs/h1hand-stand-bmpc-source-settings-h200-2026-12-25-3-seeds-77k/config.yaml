env:
  task: h1hand-stand
  num_envs: 16
  episode_length: null
  action_repeat: null
model:
  size: 5M
  latent_dim: 512
  enc_dim: 256
  num_enc_layers: 2
  mlp_dim: 512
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
  termination: false
planner:
  horizon: 3
  num_samples: 512
  iterations: 6
  extra_iterations_large_action: 2
  num_elites: 64
  num_pi_trajs: 24
  min_std: 0.05
  max_std: 2.0
  temperature: 0.5
  unroll_iterations: false
  plan_matmul_dtype: bfloat16
replay:
  capacity: 1000000
  batch_size: 256
optim:
  lr: 0.0003
  enc_lr_scale: 0.3
  grad_clip_norm: 20.0
  policy_adam_eps: 1.0e-05
  tau: 0.01
  rho: 0.5
  consistency_coef: 10.0
  reward_coef: 0.1
  value_coef: 0.1
  termination_coef: 1.0
  entropy_coef: 0.0001
  entropy_tanh_jacobian: false
  discount: 0.99
  discount_min: 0.95
  discount_max: 0.995
  bootstrap_terminations: true
agent:
  sampling_policies:
  - bc
  pi_s_objective: kl_regularized
  kl_coef: 1.0
  kl_reduction: mean
  bc_divergence: reverse
  reg_coef: 1.0
  bc_coef: 1.0
  bc_entropy_coef: 0.0
  bc_kl_scale: true
  branch_pi_trajs: 12
  branch_elites: 32
  plan_target: elite
  reanalyze_interval: 10
  reanalyze_batch: 20
  reanalyze_log_std_min: -2.0
  reanalyze_log_std_max: 1.0
gating:
  gate_bc: false
  gate_reg: true
  n_bc: 16
  n_reg: 16
  bc_lambda: null
  shared_latent_q: true
train:
  algo: bmpc
  steps: 100000
  seed: 0
  seeds: 3
  devices: null
  utd: 1.0
  seed_steps: null
  pretrain_policies: false
  eval_every: 25000
  eval_episodes: 10
logging:
  run_dir: /tmp/gem_runs/h1hand-stand-bmpc
  log_every: 1000
  progress: false
  record: false
checkpoint:
  checkpoint_every: 0
  keep: 3
  save_replay: false
preset: null
