"""Speed and memory measurements (``python -m benchmarks --out FILE.json``); never timed in unit tests."""
