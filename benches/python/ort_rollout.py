"""Python's onnxruntime on the committed PASTEL: the rollouts of benches/runtime.rs, timed.

Called by `cargo bench --bench runtime` (not by hand): argv = models folder, a work folder
holding the spec encoder's inputs (features.f32, lengths.f32) and the initial states
(starts.f32) as the Rust side made them, starts per spec, timed passes. Writes acts.f64
(ns per tick), rollouts.f64 (ns per rollout) and states.f64 (the last pass's trajectories).
The loop is the Rust Planner's: per tick the previous executed action, the spec token, the
state; the action is clamped to |u| <= 0.5 and the state stepped with p += v, v += u.
"""

import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

models, work, starts_per_spec, passes = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
options = ort.SessionOptions()
options.intra_op_num_threads = 1
options.inter_op_num_threads = 1
decode = ort.InferenceSession(str(models / "pastel.onnx"), options, providers=["CPUExecutionProvider"])
encoder = ort.InferenceSession(str(models / "pastel-spec.onnx"), options, providers=["CPUExecutionProvider"])
inputs = {i.name: i.shape for i in decode.get_inputs()}
cache_shape, cross_shape = inputs["past_key_values"], inputs["past_cross"]
s, f = encoder.get_inputs()[0].shape[1:]

lengths = np.fromfile(work / "lengths.f32", dtype=np.float32).astype(int)
features = np.fromfile(work / "features.f32", dtype=np.float32).reshape(len(lengths), s, f)
starts = np.fromfile(work / "starts.f32", dtype=np.float32).reshape(-1, 4).astype(np.float64)


def step(kind, position, features, embedding, cache, cross):
    out = decode.run(None, {
        "kind": np.array([kind], dtype=np.int64),
        "position": np.array([position], dtype=np.int64),
        "features": np.asarray(features, dtype=np.float32).reshape(1, 4),
        "spec_embedding": embedding,
        "past_key_values": cache,
        "past_cross": cross,
    })
    return out[0][0], out[2], out[3]


acts, rollouts, trajectories = [], [], []
for p in range(passes + 1):
    trajectories = []
    for k in range(len(lengths)):
        for start in starts[k * starts_per_spec:(k + 1) * starts_per_spec]:
            begin = time.perf_counter_ns()
            padding = np.arange(s) >= lengths[k]
            embedding = encoder.run(None, {
                "spec_tokens": features[k:k + 1],
                "spec_padding": padding.reshape(1, s),
            })[0]
            cache = np.zeros(cache_shape, dtype=np.float32)
            cross = np.zeros(cross_shape, dtype=np.float32)
            position, pending, state, states = 0, None, start.copy(), [start.copy()]
            for t in range(30):
                tick = time.perf_counter_ns()
                if pending is not None:
                    _, cache, cross = step(2, position, [pending[0], pending[1], 0, 0], embedding, cache, cross)
                    position += 1
                _, cache, cross = step(0, position, [0, 0, 0, 0], embedding, cache, cross)
                position += 1
                action, cache, cross = step(1, position, state.astype(np.float32), embedding, cache, cross)
                position += 1
                tick = time.perf_counter_ns() - tick
                u = np.clip(action.astype(np.float64), -0.5, 0.5)
                if not np.all(np.isfinite(u)):
                    u = np.zeros(2)
                pending = u.astype(np.float32)
                state = np.array([state[0] + state[2], state[1] + state[3], state[2] + u[0], state[3] + u[1]])
                states.append(state.copy())
                if p > 0:
                    acts.append(tick)
            if p > 0:
                rollouts.append(time.perf_counter_ns() - begin)
            trajectories.append(states)

np.array(acts, dtype="<f8").tofile(work / "acts.f64")
np.array(rollouts, dtype="<f8").tofile(work / "rollouts.f64")
np.array(trajectories, dtype="<f8").tofile(work / "states.f64")
