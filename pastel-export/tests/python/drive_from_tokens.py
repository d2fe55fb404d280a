"""PASTEL's committed ONNX graphs in closed loop, from the files of `pastel-export tokens` alone.

Usage: PYTHONPATH=.ort python3 drive_from_tokens.py MODELS TOKENS X Y VX VY OUT
MODELS holds pastel.onnx, pastel-spec.onnx and pact.onnx; TOKENS is the folder the tokens
command wrote (spec.json and one .npy per input of the spec encoder). Writes the executed
states, `[steps + 1, 4]` float64, to OUT (.npy). The Rust test `tokens_cli.rs` compares them
with the native runtime's rollout. It then checks that both decode steps refuse a token kind
outside their own (PASTEL 0..=2, PACT 1..=2) with an error naming the kind check.

Nothing here knows the tokenizer: the spec's numbers come from the .npy files, the episode
length and the actuator box from spec.json. The loop is the protocol of docs/export.md.
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def main(models, tokens, start, out):
    meta = json.loads((tokens / "spec.json").read_text())
    decode, encoder = session(models / "pastel.onnx"), session(models / "pastel-spec.onnx")
    feeds = {i.name: np.load(tokens / f"{i.name}.npy") for i in encoder.get_inputs()}
    embedding = encoder.run(None, feeds)[0]
    shapes = {i.name: i.shape for i in decode.get_inputs()}
    cache = np.zeros(shapes["past_key_values"], dtype=np.float32)
    cross = np.zeros(shapes["past_cross"], dtype=np.float32)
    bounds = dict(zip(meta["channels"], meta["channel_bounds"]))
    lo = np.array([bounds["ux"][0], bounds["uy"][0]])
    hi = np.array([bounds["ux"][1], bounds["uy"][1]])

    def step(kind, position, features):
        nonlocal cache, cross
        action, _, cache, cross = decode.run(None, {
            "kind": np.array([kind], dtype=np.int64),
            "position": np.array([position], dtype=np.int64),
            "features": np.asarray(features, dtype=np.float32).reshape(1, 4),
            "spec_embedding": embedding,
            "past_key_values": cache,
            "past_cross": cross,
        })
        return action[0]

    state, executed, position, states = start.copy(), None, 0, [start.copy()]
    for _ in range(meta["steps"]):
        if executed is not None:  # a_{t-1}, as executed
            step(2, position, [executed[0], executed[1], 0.0, 0.0])
            position += 1
        step(0, position, [0.0] * 4)  # the spec token
        position += 1
        action = step(1, position, state)  # s_t: a_t is read here
        position += 1
        executed = np.clip(action.astype(np.float64), lo, hi)
        state = np.array([state[0] + state[2], state[1] + state[3],
                          state[2] + executed[0], state[3] + executed[1]])
        states.append(state.copy())
    np.save(out, np.array(states))

    refused(decode, [3, -1, 100], "pastel.onnx", embedding)
    refused(session(models / "pact.onnx"), [0, 3, -1], "pact.onnx", None)


def refused(graph, kinds, name, embedding):
    """Each of `kinds` must fail in the decode step with the kind check named."""
    shapes = {i.name: i.shape for i in graph.get_inputs()}
    for kind in kinds:
        feeds = {
            "kind": np.array([kind], dtype=np.int64),
            "position": np.array([0], dtype=np.int64),
            "features": np.zeros((1, 4), dtype=np.float32),
            "past_key_values": np.zeros(shapes["past_key_values"], dtype=np.float32),
        }
        if embedding is not None:
            feeds["spec_embedding"] = embedding
            feeds["past_cross"] = np.zeros(shapes["past_cross"], dtype=np.float32)
        try:
            graph.run(None, feeds)
        except Exception as e:  # onnxruntime raises its own classes for a failed Gather
            if "kind_check" not in str(e):
                sys.exit(f"{name}: kind {kind} failed without naming the kind check: {e}")
            continue
        sys.exit(f"{name}: kind {kind} was accepted")


if __name__ == "__main__":
    if len(sys.argv) != 8:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), Path(sys.argv[2]),
         np.array([float(v) for v in sys.argv[3:7]]), Path(sys.argv[7]))
