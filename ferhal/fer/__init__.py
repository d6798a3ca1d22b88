"""The FER runner: ONNX models, face detection, ensemble votes and temporal smoothing."""
