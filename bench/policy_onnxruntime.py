#!/usr/bin/env python3
"""Reference for `cdpr bench`'s policy_inference_us: the same ONNX file, one state at a time,
run by onnxruntime (single thread), timed the same way. Prints one JSON object.

Usage: python3 bench/policy_onnxruntime.py MODEL.onnx [N]
Needs: pip install onnxruntime numpy. The figure includes Python's call overhead (a few us).
"""
import json
import sys
import time

import numpy as np
import onnxruntime as ort


def main():
    path = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 10000
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    states = rng.uniform(-1.0, 1.0, size=(n, 1, 28)).astype(np.float32)
    for s in states[:200]:
        sess.run(["action"], {"state": s})
    us = []
    for s in states:
        t = time.perf_counter()
        sess.run(["action"], {"state": s})
        us.append((time.perf_counter() - t) * 1e6)
    us.sort()
    print(json.dumps({
        "onnxruntime_version": ort.__version__,
        "p50": us[len(us) // 2],
        "p99": us[int(0.99 * (len(us) - 1))],
        "samples": n,
    }))


if __name__ == "__main__":
    main()
