"""The FER runner: ONNX models, face detection, ensemble votes and temporal smoothing.

from ferhal.fer import Recognizer
faces = Recognizer.load("default")(bgr_image)   # list of FaceResult, largest first
"""

from .detect import DetectorConfig, FaceDetector
from .images import ImageError
from .metadata import ModelInfo
from .model import Model, load_model
from .recognizer import FaceResult, Recognizer
from .smoothing import ModeFilter

__all__ = [
    "DetectorConfig",
    "FaceDetector",
    "FaceResult",
    "ImageError",
    "Model",
    "ModelInfo",
    "ModeFilter",
    "Recognizer",
    "load_model",
]
