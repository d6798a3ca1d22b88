"""The FER runner: ONNX models, face detection, ensemble votes and temporal smoothing.

from ferhal.fer import Recognizer
faces = Recognizer.load("default")(bgr_image)   # list of FaceResult, largest first
"""

from .detect import Detection, DetectorConfig, FaceDetector
from .images import ImageError
from .metadata import ModelInfo
from .model import Model, load_model
from .recognizer import FaceResult, Recognizer
from .smoothing import ModeFilter
from .tracking import FaceTracker

__all__ = [
    "Detection",
    "DetectorConfig",
    "FaceDetector",
    "FaceResult",
    "FaceTracker",
    "ImageError",
    "Model",
    "ModelInfo",
    "ModeFilter",
    "Recognizer",
    "load_model",
]
