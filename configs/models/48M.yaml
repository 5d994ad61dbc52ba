# TD-MPC2 model size 48M (about 48M parameters for a humanoid-sized task).
model:
  size: 48M
  enc_dim: 1792
  mlp_dim: 1792
  latent_dim: 768
  num_enc_layers: 4
