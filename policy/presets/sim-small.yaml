# A policy that trains on 2 CPU cores against the simulator (bench/sim_eval.py): a tiny ViT trained from
# scratch on the simulator's 64x64 views (16x16 patches: 16 tokens, so no resize and little compute),
# a narrow DiT. Everything not listed keeps the paper value (config.py defaults).
model:
  emb_dim: 128
  depth: 3
  heads: 4
  attn_dropout: 0.1
  mask_unrevealed: true
  encoder:
    name: vit_tiny_patch16_224
    pretrained: false
    image_size: 64
    model_kwargs: {patch_size: 16, embed_dim: 64, depth: 2, num_heads: 2}
data:
  num_workers: 1
train:
  epochs: 30
  batch_size: 32
  lr: 1.0e-3
  backbone_lr: 1.0e-3  # trained from scratch: no reason to hold the encoder back
  warmup_steps: 100
  bf16: false
  val_every_epochs: 5
  checkpoint_every_epochs: 10
