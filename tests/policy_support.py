"""Shared by the tests that train or run a policy: a model that trains in about a second."""

TINY_MODEL = [
    "model.emb_dim=32",
    "model.depth=1",
    "model.heads=2",
    "model.encoder.image_size=16",
    "model.encoder.model_kwargs={patch_size: 8, embed_dim: 32, depth: 1, num_heads: 2}",
]
TINY_TRAINING = ["train.batch_size=8", "data.num_workers=0"]
