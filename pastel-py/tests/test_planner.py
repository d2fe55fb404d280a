"""Planner and the files it reads: hostile weights, scenarios, states and call orders are
Python exceptions, and a refused call changes nothing."""

import numpy as np
import pytest

import pastel
from conftest import PAPER


@pytest.fixture(scope="module")
def weight_bytes(pastel_weights):
    return pastel_weights.read_bytes()


def test_weights_from_bytes_plan_as_from_the_path(paper, pastel_weights, weight_bytes):
    spec, start = paper.specs["phi3"], paper.draw_start(0, 2)
    by_path = pastel.rollout(pastel_weights, scenario=paper, spec=spec, start=start)
    by_bytes = pastel.rollout(weight_bytes, scenario=str(PAPER), spec=spec, start=start)
    assert np.array_equal(by_path["states"], by_bytes["states"])


def test_files_that_are_not_weight_files(paper, weight_bytes, tmp_path):
    cases = {
        b"": "truncated|fewer|header",
        b"hello world" * 100: "not a PASTEL weight file",
        weight_bytes[:1000]: "truncated|fewer",
        weight_bytes[: len(weight_bytes) // 2]: "truncated|fewer|length",
        weight_bytes[:8] + b"\xff\xff\xff\x7f" + weight_bytes[12:]: "version",
    }
    flipped = bytearray(weight_bytes)
    flipped[len(flipped) // 2] ^= 0x40
    cases[bytes(flipped)] = "checksum"
    for data, needle in cases.items():
        with pytest.raises(pastel.WeightsError, match=needle):
            pastel.Planner(data, scenario=paper)
        path = tmp_path / "bad.pstw"
        path.write_bytes(data)
        with pytest.raises(pastel.WeightsError, match="bad.pstw"):
            pastel.Planner(path, scenario=paper)
    assert issubclass(pastel.WeightsError, ValueError)


def test_files_that_cannot_be_read(paper, tmp_path):
    with pytest.raises(FileNotFoundError) as caught:
        pastel.Planner(tmp_path / "pastle.pstw", scenario=paper)
    assert caught.value.filename == str(tmp_path / "pastle.pstw")
    with pytest.raises(IsADirectoryError):
        pastel.Planner(tmp_path, scenario=paper)
    with pytest.raises(TypeError, match="weights must be"):
        pastel.Planner(12, scenario=paper)
    with pytest.raises(TypeError):
        pastel.Planner(tmp_path / "x.pstw")  # the scenario is required


def test_scenarios_that_are_not_scenarios(pastel_weights, tmp_path):
    with pytest.raises(FileNotFoundError):
        pastel.Scenario(PAPER.parent / "papr.toml")
    with pytest.raises(FileNotFoundError):
        pastel.Planner(pastel_weights, scenario=str(PAPER.parent / "papr.toml"))
    bad = tmp_path / "bad.toml"
    for text, needle in (
        ("[dynamics\n", "TOML|expected"),
        (PAPER.read_text().replace("horizon = 30", "horizon = 0"), "dynamics.horizon"),
        (PAPER.read_text() + "\n[surprise]\nx = 1\n", "surprise|unknown"),
        (PAPER.read_text().replace('phi3 = "F[0,15]', 'phi3 = "F[0,15'), "phi3"),
    ):
        bad.write_text(text)
        with pytest.raises(pastel.ScenarioError, match=needle):
            pastel.Scenario(bad)
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(pastel.ScenarioError, match="UTF-8"):
        pastel.Scenario(bad)
    with pytest.raises(TypeError, match="scenario must be"):
        pastel.Planner(pastel_weights, scenario=3.5)


def test_the_scenario_as_python_sees_it(paper):
    assert paper.horizon == 30 and paper.channels == ["x", "y", "vx", "vy", "ux", "uy"]
    assert paper.regions["O1"] == (4.0, 6.0, 4.0, 6.0)
    assert set(paper.specs) == {"phi1", "phi2", "phi3"}
    assert paper.state_bounds == [(0.0, 10.0), (0.0, 10.0), (-1.0, 1.0), (-1.0, 1.0)]
    assert paper.action_bounds == [(-0.5, 0.5), (-0.5, 0.5)]
    assert paper.step([1.0, 2.0, 0.5, -0.5], [0.25, 0.5]).tolist() == [1.5, 1.5, 0.75, 0.0]
    assert paper.clamp([3.0, -0.1]).tolist() == [0.5, -0.1]
    with pytest.raises(ValueError, match="not finite"):
        paper.clamp([np.nan, 0.0])
    start = paper.draw_start(0, 7)
    assert start.tolist() == paper.draw_start(0, 7).tolist() and start[2:].tolist() == [0, 0]
    assert not any(x0 <= start[0] <= x1 and y0 <= start[1] <= y1
                   for x0, x1, y0, y1 in paper.regions.values())
    assert str(paper.path).endswith("paper.toml") and "pastel.Scenario" in repr(paper)


@pytest.mark.parametrize("mode", ["off", "safety", "guided", "repair"])
def test_bad_states_and_actions_are_refused_and_change_nothing(paper, pastel_weights, mode):
    spec, start = paper.specs["phi2"], paper.draw_start(0, 4)
    clean, poked = (pastel.Planner(pastel_weights, scenario=paper, shield=mode) for _ in range(2))
    with pytest.raises(RuntimeError, match="reset"):
        poked.act(start)
    for p in (clean, poked):
        p.reset(spec)
    x = start
    for t in range(4):
        for bad, error in (([np.nan, 1.0, 0.0, 0.0], ValueError), ([1.0, np.inf, 0.0, 0.0], ValueError),
                           ([1e39, 1.0, 0.0, 0.0], ValueError), ([1.0, 2.0], ValueError),
                           (["x", 1, 2, 3], TypeError), (None, TypeError)):
            with pytest.raises(error):
                poked.act(bad)
        u, v = clean.act(x), poked.act(x)
        assert u.tolist() == v.tolist() and u.dtype == np.float64 and u.shape == (2,)
        for bad in ([np.nan, 0.0], [0.0, -np.inf], [0.1]):
            with pytest.raises(ValueError):
                poked.executed(bad)
        u = paper.clamp(u)
        clean.executed(u)
        poked.executed(u)
        x = paper.step(x, u)


def test_spec_errors_at_reset_are_located_in_the_spec(paper, pastel_weights):
    planner = pastel.Planner(pastel_weights, scenario=paper)
    text = "F[0,15] R1 &\n  G[0,30] !(x > 4 & y <)"
    with pytest.raises(pastel.SpecError) as caught:
        planner.reset(text)
    assert caught.value.line == 2 and caught.value.offset == text.index(")")
    with pytest.raises(pastel.SpecError, match="looks 45 steps ahead"):
        planner.reset("F[0,45] R1")
    assert planner.spec is None
    with pytest.raises(RuntimeError, match="reset"):
        planner.act([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(pastel.SpecError, match="guidance needs bounded") as caught:
        pastel.Planner(pastel_weights, scenario=paper, shield="guided").reset("F R1")
    assert caught.value.offset == 0


def test_executed_without_an_act_to_answer(paper, pastel_weights):
    planner = pastel.Planner(pastel_weights, scenario=paper)
    planner.reset(paper.specs["phi3"])
    with pytest.raises(RuntimeError):
        planner.executed([0.0, 0.0])


def test_a_file_too_large_is_refused_before_it_is_read(paper, tmp_path):
    # A regular file says its size: a 4 GiB one is refused at once, not after 1 GiB of it
    # was read into memory (measured in a fresh interpreter: its peak resident memory).
    import subprocess
    import sys

    huge = tmp_path / "huge.pstw"
    with open(huge, "wb") as f:
        f.truncate(4 << 30)                        # sparse: no disk space taken
    code = ("import resource, pastel\n"
            f"s = pastel.Scenario({str(PAPER)!r})\n"
            "try:\n"
            f"    pastel.Planner({str(huge)!r}, scenario=s)\n"
            "except ValueError as e:\n"
            "    print(e)\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert "larger than 1073741824 bytes" in out[0]
    assert int(out[1]) < 512 * 1024                # KiB: nowhere near the 1 GiB read before


def test_the_scenario_steps_only_finite_states_and_actions(paper):
    for state, action in (([np.nan, 1.0, 0.0, 0.0], [0.0, 0.0]),
                          ([1.0, 1.0, 0.0, 0.0], [np.inf, 0.0]),
                          ([1.0, -np.inf, 0.0, 0.0], [0.0, 0.0])):
        with pytest.raises(ValueError, match="not finite"):
            paper.step(state, action)


def test_executed_after_a_refused_reset_has_no_episode(paper, pastel_weights):
    planner = pastel.Planner(pastel_weights, scenario=paper)
    planner.reset(paper.specs["phi3"])
    planner.act([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(pastel.SpecError):
        planner.reset("F[0,15] R9")                 # no such region: the episode is over
    with pytest.raises(RuntimeError, match="no episode"):
        planner.executed([0.0, 0.0])
    with pytest.raises(RuntimeError, match="no episode"):
        planner.act([1.0, 1.0, 0.0, 0.0])
