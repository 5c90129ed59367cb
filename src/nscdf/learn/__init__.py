"""nscdf.learn: the nSCDF network, training, the combined field (eq. 4) and metrics."""

from nscdf.learn.field import NeuralSCDF, SignedDistanceField, calibrate_margin
from nscdf.learn.metrics import classification_metrics
from nscdf.learn.model import SCDFNet, load_model, save_model
from nscdf.learn.train import train_model

__all__ = [
    "NeuralSCDF",
    "SCDFNet",
    "SignedDistanceField",
    "calibrate_margin",
    "classification_metrics",
    "load_model",
    "save_model",
    "train_model",
]
