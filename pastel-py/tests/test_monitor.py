"""Monitor: one sample at a time, the same values as offline, sound bounds, and bad samples
refused without changing anything."""

import numpy as np
import pytest

import pastel

SPECS = [
    "F[0,3] x > 0.5",
    "G[0,4] (x > -1 | y < 0)",
    "x > 0 U[1,3] y > 0.5",
    "F[0,5] (x > 0 & F[0,3] y > 0.2) & G[0,8] !(x > 1.5 & y > 1.5)",
    "(x > 0 -> F[2,4] y < 0) & G[1,2] x + y <= 2.5",
]


def trace(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 0.4, size=(n, 2)), axis=0)


def test_the_verdicts_of_a_short_trace():
    m = pastel.Monitor(pastel.parse("F[0,2] x > 1", ["x"]))
    verdicts = [m.push([v]) for v in (0.0, 0.5, 3.0, 2.0)]
    assert [v.time for v in verdicts] == [None, None, 0, 1]
    assert [v.robustness for v in verdicts] == [None, None, 2.0, 2.0]
    # F only rises: the lower bound is the best so far, the upper unknown until determined.
    assert [(v.lower, v.upper) for v in verdicts] == [
        (-1.0, np.inf), (-0.5, np.inf), (2.0, 2.0), (2.0, 2.0)]
    assert [v.step for v in verdicts] == [0, 1, 2, 3]
    assert verdicts[2].secured and not verdicts[2].lost
    assert "Verdict(step=2, time=0, robustness=2.0" in repr(verdicts[2])
    assert m.steps == 4 and m.horizon == 2 and m.bounds == (2.0, 2.0)


@pytest.mark.parametrize("text", SPECS)
def test_streamed_values_are_the_offline_ones_and_the_bounds_hold(text):
    phi = pastel.parse(text, ["x", "y"])
    samples = trace(200, seed=len(text))
    offline = phi.robustness(samples)
    m = pastel.Monitor(phi)
    streamed = []
    for sample in samples:
        v = m.push(sample)
        assert v.lower <= offline[0] <= v.upper
        if v.time is not None:
            streamed.append((v.time, v.robustness))
    assert streamed == list(enumerate(offline.tolist()))
    # The final bounds are ρ(φ, 0) itself.
    assert m.bounds == (offline[0], offline[0])


@pytest.mark.parametrize("text", SPECS)
def test_push_many_is_push_in_a_loop(text):
    phi = pastel.parse(text, ["x", "y"])
    samples = trace(150, seed=3)
    one, many = pastel.Monitor(phi), pastel.Monitor(phi)
    verdicts = [one.push(s) for s in samples]
    out = many.push_many(samples[:70])
    rest = many.push_many(samples[70:])
    times = np.concatenate([out["time"], rest["time"]])
    values = np.concatenate([out["robustness"], rest["robustness"]])
    assert times.dtype == np.int64 and values.dtype == np.float64
    assert times.tolist() == [v.time for v in verdicts if v.time is not None]
    assert values.tolist() == [v.robustness for v in verdicts if v.time is not None]
    lower = np.concatenate([out["lower"], rest["lower"]])
    upper = np.concatenate([out["upper"], rest["upper"]])
    assert lower.tolist() == [v.lower for v in verdicts]
    assert upper.tolist() == [v.upper for v in verdicts]


def test_a_nan_sample_is_refused_and_changes_nothing():
    phi = pastel.parse(SPECS[3], ["x", "y"])
    samples = trace(40)
    clean, poked = pastel.Monitor(phi), pastel.Monitor(phi)
    for i, sample in enumerate(samples):
        if i in (3, 17):
            for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan]):
                with pytest.raises(ValueError, match="NaN or infinite"):
                    poked.push(bad)
        assert poked.push(sample).__repr__() == clean.push(sample).__repr__()
    assert poked.steps == clean.steps == 40


def test_push_many_refuses_non_finite_rows_before_pushing_any():
    m = pastel.Monitor(pastel.parse("F[0,2] x > 0", ["x", "y"]))
    samples = trace(10)
    samples[6, 1] = np.nan
    with pytest.raises(ValueError, match=r"samples\[6, 1\] \(channel `y`\)"):
        m.push_many(samples)
    assert m.steps == 0


def test_reset_forgets_every_sample():
    phi = pastel.parse(SPECS[1], ["x", "y"])
    m = pastel.Monitor(phi)
    samples = trace(30)
    first = [repr(m.push(s)) for s in samples]
    m.reset()
    assert m.steps == 0 and m.bounds == (-np.inf, np.inf)
    assert [repr(m.push(s)) for s in samples] == first


def test_an_unbounded_operator_is_a_located_spec_error():
    with pytest.raises(pastel.SpecError, match="unbounded `G`") as caught:
        pastel.Monitor(pastel.parse("F[0,3] x > 0 &\n  G x < 5", ["x"]))
    assert (caught.value.line, caught.value.column) == (2, 3)


def test_windows_past_the_buffer_are_refused_with_what_to_use():
    with pytest.raises(ValueError, match="offline robustness"):
        pastel.Monitor(pastel.parse("G[0,100000] x > 0", ["x"]))


@pytest.mark.parametrize(
    "sample, error, needle",
    [
        ([1.0], ValueError, "has 1 values, the formula 2"),
        ([1.0, 2.0, 3.0], ValueError, "has 3 values"),
        ([], ValueError, "has 0 values"),
        (["a", 1.0], TypeError, r"sample\[0\] is not a real number"),
        ([[1.0, 2.0]], TypeError, r"sample\[0\]"),
        (np.zeros((1, 2)), ValueError, "1-D"),
        ("ab", TypeError, "sample"),
        (None, TypeError, "sample"),
        (np.array([1 + 2j, 0]), TypeError, "sample"),
    ],
)
def test_malformed_samples_are_exceptions(sample, error, needle):
    m = pastel.Monitor(pastel.parse("F[0,2] x > 0", ["x", "y"]))
    with pytest.raises(error, match=needle):
        m.push(sample)
    assert m.steps == 0


def test_samples_of_any_real_sequence():
    m = pastel.Monitor(pastel.parse("x + y > 0", ["x", "y"]))
    for sample in ([1, 2], (1.0, 2), np.array([1, 2], dtype=np.int32),
                   np.array([1.0, 2.0], dtype=np.float32), np.array([1.0, 0.0, 2.0])[::2]):
        assert m.push(sample).robustness == 3.0
