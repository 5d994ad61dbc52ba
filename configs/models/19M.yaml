# TD-MPC2 model size 19M (about 19M parameters for a humanoid-sized task).
model:
  size: 19M
  enc_dim: 1024
  mlp_dim: 1024
  latent_dim: 768
  num_enc_layers: 3
