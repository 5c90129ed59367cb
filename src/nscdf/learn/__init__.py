"""nscdf.learn: the nSCDF network, training, the combined field (eq. 4) and metrics."""

from nscdf.learn.field import NeuralSCDF, SignedDistanceField, calibrate_margin
from nscdf.learn.metrics import classification_metrics
from nscdf.learn.model import SCDFNet, load_model, save_model
from nscdf.learn.train import train_model
from nscdf.learn.world_field import load_world_field, model_paths

__all__ = [
    "NeuralSCDF",
    "SCDFNet",
    "SignedDistanceField",
    "calibrate_margin",
    "classification_metrics",
    "load_model",
    "load_world_field",
    "model_paths",
    "save_model",
    "train_model",
]
