"""parse, Formula: horizons, the canonical text, and robustness values checked by hand from
the definitions of docs/stl.md."""

import numpy as np
import pytest

import pastel


def rho(text, channels, rows):
    return pastel.parse(text, channels).robustness(np.array(rows, dtype=np.float64)).tolist()


def test_eventually_takes_the_best_of_its_window():
    # ρ(F[0,2] x > 1, t) = max(x(t..t+2)) - 1, defined for t = 0, 1 of four samples.
    assert rho("F[0,2] x > 1", ["x"], [[0.0], [0.5], [3.0], [2.0]]) == [2.0, 2.0]


def test_always_takes_the_worst_of_its_window():
    assert rho("G[0,1] x >= 0", ["x"], [[1.0], [2.0], [-1.0], [3.0]]) == [1.0, -1.0, -1.0]


def test_until_holds_phi_up_to_the_step_before_psi():
    # ρ(φ U[1,2] ψ, t) = max over t' in [t+1, t+2] of min(ψ(t'), min φ(t..t'-1)):
    # t = 0: max(min(-1, 1), min(4, min(1, 2))) = 1; t = 1: max(min(4, 2), min(0, 2)) = 2.
    rows = [[1.0, -5.0], [2.0, -1.0], [3.0, 4.0], [-1.0, 0.0]]
    assert rho("x > 0 U[1,2] y > 0", ["x", "y"], rows) == [1.0, 2.0]


def test_boolean_connectives_and_linear_predicates():
    xy = ["x", "y"]
    assert rho("x > 1 -> y < 0", xy, [[3.0, 2.0], [0.0, 5.0]]) == [-2.0, 1.0]
    assert rho("!(x > 1) | y > 4", xy, [[3.0, 2.0]]) == [-2.0]
    assert rho("2 * x - y + 1 >= 0.5", xy, [[1.0, 1.0]]) == [1.5]
    assert rho("true", ["x"], [[0.0]]) == [np.inf]
    assert rho("false & x > 0", ["x"], [[0.0]]) == [-np.inf]


def test_the_readme_example():
    phi = pastel.parse(
        "let goal = x >= 7 & x <= 9 & y >= 7 & y <= 9;\nF[0,3] goal & G[0,3] y >= 0",
        ["x", "y"],
    )
    samples = np.array([[2.0, 2.0], [5.0, 5.0], [8.0, 8.0], [8.5, 8.0]])
    assert phi.horizon == 3
    assert phi.robustness(samples).tolist() == [1.0]
    assert phi.satisfied(samples)


def test_robustness_is_empty_where_undefined_and_satisfied_says_so():
    phi = pastel.parse("G[0,5] x > 0", ["x"])
    out = phi.robustness(np.ones((5, 1)))
    assert out.shape == (0,) and out.dtype == np.float64
    with pytest.raises(ValueError, match="needs 6 samples"):
        phi.satisfied(np.ones((5, 1)))
    assert not pastel.parse("x > 1", ["x"]).satisfied([[1.0]])  # ρ = 0 does not satisfy


def test_the_paper_specs_have_horizon_30(paper):
    for name in ("phi1", "phi2", "phi3"):
        lets = "".join(
            f"let {r} = x >= {x0} & x <= {x1} & y >= {y0} & y <= {y1};\n"
            for r, (x0, x1, y0, y1) in paper.regions.items()
        )
        phi = pastel.parse(lets + paper.specs[name], paper.channels)
        assert phi.horizon == 30, name


def test_the_canonical_text_parses_back_to_itself():
    channels = ["x", "y"]
    phi = pastel.parse("always[0,3] (x < 1 and not y >= 2)", channels)
    assert str(phi) == "G[0,3] (-x > -1.0 & !y >= 2.0)"
    again = pastel.parse(str(phi), channels)
    assert str(again) == str(phi)
    assert phi.text == "always[0,3] (x < 1 and not y >= 2)"
    assert phi.channels == channels
    assert "pastel.parse(" in repr(phi)


def test_a_spec_error_has_its_byte_line_and_column():
    text = "G[0,5] x > 0\n& z < 1"
    with pytest.raises(pastel.SpecError) as caught:
        pastel.parse(text, ["x", "y"])
    err = caught.value
    assert isinstance(err, ValueError)
    assert (err.offset, err.line, err.column) == (text.index("z"), 2, 3)
    assert "unknown name" in str(err) and "(line 2, column 3)" in str(err)
    assert "  | & z < 1" in str(err)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("G[5,2] x > 0", "empty interval"),
        ("x * x > 1", "non-linear"),
        ("F[0,1] x >", "expected"),
        ("x > 1e999", "not a finite f64"),
        ("(" * 200 + "x > 0" + ")" * 200, "nests too deeply"),
        ("", "expected"),
        ("x > 0 junk", "unexpected text"),
    ],
)
def test_malformed_specs_are_spec_errors(text, needle):
    with pytest.raises(pastel.SpecError, match=needle) as caught:
        pastel.parse(text, ["x"])
    assert caught.value.offset is not None and caught.value.line >= 1


def test_channel_lists_are_checked():
    with pytest.raises(ValueError, match="at least one"):
        pastel.parse("true", [])
    with pytest.raises(ValueError, match="appears twice"):
        pastel.parse("x > 0", ["x", "x"])
    with pytest.raises(TypeError):
        pastel.parse("x > 0", "x")  # a str is not a list of names
    with pytest.raises(TypeError):
        pastel.parse(None, ["x"])


def test_a_large_conjunction_parses_at_the_tools_capacity():
    text = " & ".join(f"x > {i}" for i in range(3000))
    phi = pastel.parse(text, ["x"])
    assert phi.robustness([[5000.0]]).tolist() == [5000.0 - 2999.0]


def test_a_long_channel_list_is_checked_at_once():
    # The duplicate check scanned the names before each name: 100,000 took 8 s.
    import time

    names = [f"c{i}" for i in range(60_000)]
    start = time.perf_counter()
    with pytest.raises(ValueError, match="`c0` appears twice"):
        pastel.parse("c0 > 0", names + ["c0"])
    phi = pastel.parse("c59999 > 1", names)
    assert time.perf_counter() - start < 2.0
    row = np.zeros((1, len(names)))
    row[0, -1] = 3.0
    assert phi.robustness(row).tolist() == [2.0]


def test_a_formula_pickles_and_copies():
    import copy
    import pickle

    phi = pastel.parse("let near = x > 0.5;\nF[0,2] near & G[0,1] y < 2", ["x", "y"])
    rows = np.array([[0.0, 0.0], [1.0, 1.0], [0.2, 3.0], [2.0, 0.0]])
    again = pickle.loads(pickle.dumps(phi))
    assert isinstance(again, pastel.Formula)
    assert (str(again), again.channels, again.text) == (str(phi), phi.channels, phi.text)
    assert again.robustness(rows).tolist() == phi.robustness(rows).tolist()
    assert copy.copy(phi) is phi and copy.deepcopy(phi) is phi  # immutable


def test_a_spec_error_raised_by_python_code_has_the_attributes_too():
    err = pastel.SpecError("made here")
    assert (err.offset, err.line, err.column) == (None, None, None)
    with pytest.raises(pastel.SpecError) as caught:
        pastel.parse("x >", ["x"])
    assert caught.value.offset == 3                 # set on the instance, over the default
