# TD-MPC2 model size 5M (about 5M parameters for a humanoid-sized task).
model:
  size: 5M
  enc_dim: 256
  mlp_dim: 512
  latent_dim: 512
  num_enc_layers: 2
