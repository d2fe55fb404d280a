"""Python's onnxruntime loads every committed ONNX file and runs it once.

Usage: PYTHONPATH=.ort python3 pastel-export/tests/python/onnxruntime_loads.py models/*.onnx
(`.ci/run` installs onnxruntime and numpy into `.ort/`; the Rust test `export.rs` calls this.)
For each decode step it feeds a state token at position 0 (after a spec token for PASTEL) with
zero caches and checks that every output is finite and has its declared shape.
"""

import sys

import numpy as np
import onnxruntime as ort


def zeros(arg):
    shape = [d if isinstance(d, int) else 1 for d in arg.shape]
    kind = {"tensor(float)": np.float32, "tensor(int64)": np.int64, "tensor(bool)": np.bool_}[arg.type]
    return np.zeros(shape, dtype=kind)


def main(paths):
    for path in paths:
        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        feeds = {arg.name: zeros(arg) for arg in session.get_inputs()}
        if "kind" in feeds:
            feeds["kind"][:] = 1  # a state token
            feeds["features"][:] = [[2.0, 3.0, 0.0, 0.0]]
        if "spec_padding" in feeds:
            feeds["spec_padding"][:, 1:] = True  # one real token
        outputs = session.run(None, feeds)
        for arg, value in zip(session.get_outputs(), outputs):
            assert list(value.shape) == list(arg.shape), (path, arg.name, value.shape, arg.shape)
            assert np.isfinite(value).all(), (path, arg.name)
        print(f"{path}: {len(session.get_inputs())} inputs, {len(outputs)} outputs, ok")


if __name__ == "__main__":
    main(sys.argv[1:])
