"""The applications built on the engine: predict, demo, bench (with perf), export (ONNX)."""
