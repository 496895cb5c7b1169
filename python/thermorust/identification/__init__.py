"""System identification: excitation experiments, datasets, the NARX model and its validation."""
