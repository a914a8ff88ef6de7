"""Whole-body visuomotor policy: data windows, diffusion transformer, training, inference, evaluation."""
