# The simulator benchmark's policy (bench/sim_eval.py): the small CNN of policy/encoders.py (GroupNorm,
# spatial-softmax keypoints) trained from scratch on the simulator's 64x64 views, and a narrow DiT, so
# that collect, train and evaluate fit 2 CPU cores. Everything not listed keeps the paper value.
model:
  emb_dim: 128
  depth: 3
  heads: 4
  attn_dropout: 0.1
  mask_unrevealed: true
  encoder:
    name: cnn
    pretrained: false
    image_size: 64
    model_kwargs: {channels: [16, 32, 64], strides: [2, 2, 2], keypoints: 32}
data:
  num_workers: 1
train:
  epochs: 30
  batch_size: 32
  lr: 1.0e-3
  backbone_lr: 1.0e-3  # trained from scratch: no reason to hold the encoder back
  warmup_steps: 100
  bf16: true  # on a CPU with AVX512-BF16 or AMX only (policy/README, "bfloat16 on the CPU")
  val_every_epochs: 5
  checkpoint_every_epochs: 10
