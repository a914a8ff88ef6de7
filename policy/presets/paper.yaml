# The paper's policy (BRIEF.md §5): CLIP ViT-B/16 on 19 views at 224x224, DiT 768 x 7, 500 epochs.
# Needs a GPU. Offline machines: set model.encoder.weights_file to a local copy of the timm weights
# (model.safetensors of the Hugging Face repo timm/vit_base_patch16_clip_224.openai).
model:
  obs_history: 2
  action_horizon: 8
  emb_dim: 768
  depth: 7
  heads: 8
  attn_dropout: 0.1
  camera_embedding: true
  mask_unrevealed: false
  grad_checkpointing: false
  encoder:
    name: vit_base_patch16_clip_224.openai
    pretrained: true
    weights_file: null
    image_size: null          # the encoder's own: 224
    model_kwargs: {}
diffusion:
  train_steps: 50
  inference_steps: 16
  beta_schedule: squaredcos_cap_v2
  prediction_type: epsilon
  timestep_spacing: trailing  # inference timesteps 49, 46, 43, ..., 5, 2 (model.inference_timesteps)
  input_perturbation: 0.1
  clip_sample: true
augment:
  brightness: 0.3
  contrast: 0.4
  saturation: 0.5
  hue: 0.08
  camera_dropout: 0.1
data:
  store: null
  frame_stride: 3
  cameras: null
  val_fraction: 0.1
  only_successful: true
  rebalance_ratio: 0.5
  steering_threshold: 0.02
  num_workers: 4
train:
  epochs: 500
  max_steps: null
  batch_size: 32
  lr: 3.0e-4
  backbone_lr: 3.0e-5
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  warmup_steps: 2000
  ema_power: 0.75
  ema_max_decay: 0.9999
  seed: 0
  bf16: true
  val_every_epochs: 10
  checkpoint_every_epochs: 50
