"""spec_tokens: the spec encoder's inputs, as `pastel-export tokens` writes them."""

import subprocess

import numpy as np
import pytest

import pastel
from conftest import EXPORT_TOOL, PAPER

# Feature columns (docs/export.md): interval lo/H, hi/H, unbounded, operands/8 or target/64,
# strict, constant, 6 coefficients, then one column per kind.
KIND = {"predicate": 14, "and": 16, "always": 19, "eventually": 20}


def test_the_inputs_of_a_reach_spec(paper):
    feeds = pastel.spec_tokens("F[0,15] R1", scenario=paper)
    tokens, padding, adjacency = feeds["spec_tokens"], feeds["spec_padding"], feeds["spec_adjacency"]
    assert (tokens.shape, tokens.dtype) == ((1, 64, 23), np.float32)
    assert (padding.shape, padding.dtype) == ((1, 64), np.bool_)
    assert (adjacency.shape, adjacency.dtype) == ((1, 64, 64), np.float32)
    # F, the And of R1's four sides, the four predicates; padding after them.
    assert padding[0].tolist() == [False] * 6 + [True] * 58
    f, conj, x_lo = tokens[0, 0], tokens[0, 1], tokens[0, 2]
    assert f[1] == 15 / 30 and f[KIND["eventually"]] == 1
    assert conj[3] == 4 / 8 and conj[KIND["and"]] == 1
    # x >= 1 over x in [0, 10], normalised to [-1, 1]: x̂ >= -0.8.
    assert x_lo[KIND["predicate"]] == 1 and (x_lo[5], x_lo[6]) == (np.float32(-0.8), 1)
    assert not tokens[0, 6:].any()
    # Every real row has exactly one kind; the padding rows of the graph only their self-loop.
    assert tokens[0, :6, 12:].sum(axis=1).tolist() == [1] * 6
    assert np.array_equal(adjacency[0, 6:, 6:], np.eye(58, dtype=np.float32))


def test_a_scenario_path_is_as_good_as_a_scenario(paper):
    by_path = pastel.spec_tokens(paper.specs["phi1"], scenario=str(PAPER))
    by_object = pastel.spec_tokens(paper.specs["phi1"], scenario=paper)
    for name in by_path:
        assert np.array_equal(by_path[name], by_object[name])


@pytest.mark.skipif(not EXPORT_TOOL.exists(), reason="pastel-export not built")
@pytest.mark.parametrize("name", ["phi1", "phi2", "phi3"])
def test_the_same_numbers_as_pastel_export_tokens(paper, name, tmp_path):
    spec = tmp_path / "spec.stl"
    spec.write_text(paper.specs[name])
    subprocess.run([str(EXPORT_TOOL), "tokens", "--spec", str(spec), "--scenario", str(PAPER),
                    "--out", str(tmp_path / "out")], check=True, capture_output=True)
    feeds = pastel.spec_tokens(paper.specs[name], scenario=paper)
    for input_name, array in feeds.items():
        written = np.load(tmp_path / "out" / f"{input_name}.npy")
        assert written.dtype == array.dtype and written.shape == array.shape
        assert np.array_equal(written, array), input_name


def test_rows_and_bad_specs(paper):
    assert pastel.spec_tokens("F[0,15] R1", scenario=paper, rows=6)["spec_tokens"].shape == (1, 6, 23)
    with pytest.raises(ValueError, match="rows: 5"):
        pastel.spec_tokens("F[0,15] R1", scenario=paper, rows=5)
    for rows in (0, 4097):
        with pytest.raises(ValueError, match="must be in 1..=4096"):
            pastel.spec_tokens("F[0,15] R1", scenario=paper, rows=rows)
    text = "F[0,15] R1 & G[0,30] !R9"
    with pytest.raises(pastel.SpecError, match="unknown name") as caught:
        pastel.spec_tokens(text, scenario=paper)
    # Located in the text as given, not in the region definitions put before it.
    assert (caught.value.offset, caught.value.line, caught.value.column) == (text.index("R9"), 1, 23)
    with pytest.raises(pastel.SpecError, match="looks 40 steps ahead") as caught:
        pastel.spec_tokens("F[0,40] R1", scenario=paper)
    assert caught.value.offset is None
    with pytest.raises(TypeError, match="scenario must be"):
        pastel.spec_tokens("F[0,15] R1", scenario=42)


def test_a_number_too_large_once_scaled_is_refused_as_the_runtime_refuses_it(paper, pastel_weights):
    # x > 1e308 scales (over the workspace) past f32: the features held inf, which the
    # runtime's encoder refuses at Planner.reset; the ONNX inputs must not carry it either.
    with pytest.raises(ValueError, match="not finite"):
        pastel.spec_tokens("F[0,15] x > 1e308", scenario=paper)
    with pytest.raises(ValueError, match="not finite"):
        pastel.Planner(pastel_weights, scenario=paper).reset("F[0,15] x > 1e308")
    feeds = pastel.spec_tokens("F[0,15] x > 1e20", scenario=paper)   # large, but an f32
    assert all(np.isfinite(v).all() for v in feeds.values())
