"""Stop-line detection from the model's mask: segments, association with the map (Algorithm 1), range bins."""
