"""The stop-line model: targets, joint-learning UNet, loss, datasets, training, checkpoints, inference.

The only package that imports torch. ``targets`` and ``augment`` are numpy-only and import without torch;
import the torch modules explicitly (``from mapcheck.model.infer import Predictor``).
"""
