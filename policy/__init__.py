"""Whole-body visuomotor policy: data windows, diffusion transformer, training, inference, evaluation
controllers and metrics. Its commands (`panovine train`, `eval`, `deploy`) and the rollouts are in the app ring."""
