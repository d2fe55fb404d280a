"""Hostile arrays: every shape, dtype and layout either gives the right values or a Python
exception, never a crash. C-contiguous float64 is read in place (when no other thread runs);
the rest is converted."""

import threading
import time

import numpy as np
import pytest

import pastel

PHI = pastel.parse("F[0,3] (x > 0.5 & y < 2) | G[1,2] x + y > 1", ["x", "y"])


def samples(n=64, seed=1):
    return np.random.default_rng(seed).uniform(-3, 3, size=(n, 2))


EXPECTED = PHI.robustness(samples())


LAYOUTS = {
    "column-major": np.asfortranarray,
    "every other row": lambda a: np.repeat(a, 2, axis=0)[::2],
    "every other column": lambda a: np.stack([a[:, 0], np.zeros(len(a)), a[:, 1]], 1)[:, ::2],
    "transposed view": lambda a: a.T.copy().T,
    "big-endian": lambda a: a.astype(">f8"),
    "nested lists": lambda a: a.tolist(),
    "list of tuples": lambda a: [tuple(r) for r in a],
}


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_gives_the_values_of_the_contiguous_array(layout):
    value = LAYOUTS[layout](samples())
    assert not (isinstance(value, np.ndarray) and value.flags.c_contiguous
                and value.dtype == np.float64 and value.dtype.isnative)
    np.testing.assert_array_equal(PHI.robustness(value), EXPECTED)


def test_other_real_dtypes_are_converted():
    ints = np.random.default_rng(2).integers(-3, 4, size=(40, 2))
    want = PHI.robustness(ints.astype(np.float64))
    for dtype in (np.int8, np.int32, np.int64, np.float16, np.float32):
        np.testing.assert_array_equal(PHI.robustness(ints.astype(dtype)), want)
    np.testing.assert_array_equal(
        PHI.robustness(np.ones((5, 2), dtype=bool)), PHI.robustness(np.ones((5, 2))))


def test_a_read_only_array_is_read_in_place():
    a = samples()
    a.setflags(write=False)
    np.testing.assert_array_equal(PHI.robustness(a), EXPECTED)


def test_the_input_is_not_modified():
    a = samples()
    before = a.copy()
    PHI.robustness(a)
    np.testing.assert_array_equal(a, before)


def test_empty_traces_have_no_values():
    assert PHI.robustness(np.empty((0, 2))).shape == (0,)
    assert PHI.robustness(np.zeros((3, 2))).shape == (0,)  # shorter than the horizon
    assert PHI.robustness(np.zeros((4, 2))).shape == (1,)


@pytest.mark.parametrize(
    "value, error, needle",
    [
        (np.zeros(8), ValueError, r"2-D array \[samples, channels\], got shape \[8\] \(one channel"),
        (np.zeros((2, 2, 2)), ValueError, "2-D array"),
        (np.float64(1.0), ValueError, "2-D array"),
        (np.zeros((8, 3)), ValueError, "has 3 channels, the formula 2 \\(x, y\\)"),
        (np.zeros((8, 1)), ValueError, "has 1 channels"),
        (np.zeros((0, 0)), ValueError, "has 0 channels"),
        (np.zeros((4, 2), dtype=complex), TypeError, "samples: Cannot cast"),
        (np.array([["a", "b"]]), TypeError, "samples"),
        (np.array([[None, 1.0]], dtype=object), TypeError, "samples"),
        ([[1.0, 2.0], [3.0]], ValueError, "samples"),
        (None, TypeError, "samples"),
        ("x", TypeError, "samples"),
    ],
)
def test_malformed_arrays_are_exceptions(value, error, needle):
    with pytest.raises(error, match=needle):
        PHI.robustness(value)


def test_non_finite_values_name_their_sample_and_channel():
    for bad in (np.nan, np.inf, -np.inf):
        a = samples()
        a[17, 1] = bad
        with pytest.raises(ValueError, match=r"samples\[17, 1\] \(channel `y`\) is NaN or infinite"):
            PHI.robustness(a)


def test_arithmetic_that_overflows_into_nan_is_an_error():
    phi = pastel.parse("2 * x - 2 * y > 0", ["x", "y"])
    with pytest.raises(ValueError, match="NaN"):
        phi.robustness([[1e308, 1e308]])


def test_an_absurd_size_is_a_memory_error_not_a_crash():
    huge = np.broadcast_to(np.zeros((1, 2)), (10**12, 2))  # 16 TB once copied
    with pytest.raises(MemoryError):
        PHI.robustness(huge)


def test_large_traces_evaluate_in_threads_at_once():
    a = samples(200_000, seed=5)
    want = PHI.robustness(a)
    results = [None] * 4

    def run(i):
        results[i] = PHI.robustness(a)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for got in results:
        np.testing.assert_array_equal(got, want)


def test_a_contiguous_float64_array_is_not_copied():
    # NumPy reports its allocations to tracemalloc: a copy of the input would show in the peak.
    import tracemalloc

    a = samples(500_000, seed=6)                       # 8 MB
    for value, copied in ((a, False), (a.astype(np.float32), True), (a[::-1], True)):
        PHI.robustness(value)                          # warm: the formula keeps its scratch
        tracemalloc.start()
        PHI.robustness(value)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert (peak >= a.nbytes) == copied, (value.dtype, value.strides, peak)


def test_a_thread_writing_to_the_samples_meanwhile_changes_nothing():
    # rust-numpy's read-only borrow does not stop Python from writing to the array: with the
    # GIL released over the caller's own memory, a write landing between the formula's two
    # readings of x(0) mixed two states of the array (ρ(φ, 0) = 0.52, which neither state
    # gives). With another thread alive the samples are NumPy's copy, taken under the GIL.
    heavy = " & ".join(f"G[0,{50 + i}] y > {-1 - i}" for i in range(40))
    phi = pastel.parse(f"x > 0 & {heavy} & !(x > 0.5)", ["x", "y"])
    a = np.zeros((100_000, 2))
    a[:, 0] = 1.0
    a[:, 1] = np.random.default_rng(8).uniform(-0.5, 0.5, len(a))
    # Either state of x(0) alone: 1 gives min(1, ..., -0.5), -1e6 gives -1e6.
    consistent = (-0.5, -1e6)
    began = time.perf_counter()
    assert phi.robustness(a)[0] == -0.5
    took = time.perf_counter() - began
    during = 0
    for fraction in (0.2, 0.35, 0.5, 0.6, 0.7, 0.8, 0.9):
        a[0, 0] = 1.0
        started, wrote = threading.Event(), []

        def writer():
            started.wait()
            time.sleep(fraction * took)
            a[0, 0] = -1e6           # a scalar write: done holding the GIL
            wrote.append(time.perf_counter())

        thread = threading.Thread(target=writer)
        thread.start()
        started.set()
        rho = phi.robustness(a)
        end = time.perf_counter()
        thread.join()
        assert rho[0] in consistent, (fraction, rho[0])
        during += wrote[0] < end
    if not during:
        pytest.skip("every evaluation ended before the other thread wrote")


def test_with_another_thread_alive_the_samples_are_copied_and_the_gil_released():
    import tracemalloc

    a = samples(500_000, seed=9)
    done = threading.Event()
    other = threading.Thread(target=done.wait)
    other.start()
    try:
        PHI.robustness(a)
        tracemalloc.start()
        got = PHI.robustness(a)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    finally:
        done.set()
        other.join()
    assert peak >= a.nbytes                            # NumPy's copy, taken under the GIL
    np.testing.assert_array_equal(got, PHI.robustness(a))


def test_a_misaligned_float64_array_is_converted():
    # A C-contiguous float64 view at an odd address: read as the others, not a TypeError
    # ("The given array is not contiguous or is misaligned").
    a = samples(16)
    raw = np.frombuffer(b"\0" + a.tobytes(), dtype=np.float64, offset=1).reshape(a.shape)
    assert raw.flags.c_contiguous and not raw.flags.aligned
    np.testing.assert_array_equal(PHI.robustness(raw), PHI.robustness(a))
    assert PHI.satisfied(raw) == PHI.satisfied(a)
    m, n = pastel.Monitor(PHI), pastel.Monitor(PHI)
    assert m.push_many(raw)["lower"].tolist() == n.push_many(a)["lower"].tolist()
    one = np.frombuffer(b"\0" + a[3].tobytes(), dtype=np.float64, offset=1)
    assert repr(m.push(one)) == repr(n.push(a[3]))


def test_masked_values_are_refused_not_read_as_samples():
    a = samples(16)
    masked = np.ma.masked_array(a, mask=np.zeros_like(a, dtype=bool))
    masked[5, 1] = np.ma.masked
    for call in (PHI.robustness, PHI.satisfied, pastel.Monitor(PHI).push_many):
        with pytest.raises(ValueError, match="masked array with masked values"):
            call(masked)
    m = pastel.Monitor(PHI)
    with pytest.raises(ValueError, match="sample is a masked array"):
        m.push(masked[5])
    assert m.steps == 0
    # Nothing masked: the values, as from the plain array.
    np.testing.assert_array_equal(PHI.robustness(np.ma.masked_array(a)), PHI.robustness(a))
