# TD-MPC2 model size 1M (about 1M parameters for a humanoid-sized task).
model:
  size: 1M
  enc_dim: 256
  mlp_dim: 384
  latent_dim: 128
  num_enc_layers: 2
  num_q: 2
