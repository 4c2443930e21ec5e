"""Files: atomic writes and checked reads, run folders, where stage 1 comes from, logs, Minari, ONNX and video."""
