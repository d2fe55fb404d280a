"""rollout: one closed-loop episode of the committed models, judged; the same trajectory and
record as the rollout example, and as a Planner driven tick by tick from Python."""

import json
import subprocess

import numpy as np
import pytest

import pastel
from conftest import PAPER, ROLLOUT_EXAMPLE

MODES = ["off", "safety", "guided", "repair"]


def region_lets(scenario):
    return "".join(f"let {r} = x >= {x0} & x <= {x1} & y >= {y0} & y <= {y1};\n"
                   for r, (x0, x1, y0, y1) in scenario.regions.items())


def test_pastel_satisfies_phi3_and_the_robustness_is_the_trajectorys(paper, pastel_weights):
    start = paper.draw_start(0, 0)
    r = pastel.rollout(pastel_weights, scenario=paper, spec=paper.specs["phi3"], start=start,
                       shield="safety")
    assert r["model"] == "pastel" and r["shield"] and r["shield_mode"] == "safety"
    assert r["satisfied"] and r["robustness"] > 0
    states, actions = r["states"], r["actions"]
    assert states.shape == (31, 4) and actions.shape == (30, 2)
    assert states[0].tolist() == start.tolist() == r["start"]
    # The executed trajectory: the dynamics step by step, the actions inside the actuators.
    for t in range(30):
        assert paper.step(states[t], actions[t]).tolist() == states[t + 1].tolist()
    assert np.all(np.abs(actions) <= 0.5)
    # ρ(φ, 0) recomputed here from the samples (x, y, vx, vy, ux, uy), the last action zero.
    phi = pastel.parse(region_lets(paper) + paper.specs["phi3"], paper.channels)
    trace = np.hstack([states, np.vstack([actions, [0.0, 0.0]])])
    assert phi.robustness(trace)[0] == r["robustness"]
    for key in ("invariant_violated", "violations", "outside_bounds", "proposals_outside_box",
                "shield_changed", "smoothness", "latency_us", "first_tick_us", "planned_rho"):
        assert key in r
    assert r["latency_us"] > 0 and r["planned_rho"] is None


@pytest.mark.parametrize("mode", MODES)
def test_a_planner_driven_from_python_flies_the_rollouts_trajectory(paper, pastel_weights, mode):
    spec, start = paper.specs["phi1"], paper.draw_start(0, 3)
    r = pastel.rollout(pastel_weights, scenario=paper, spec=spec, start=start, shield=mode)
    planner = pastel.Planner(pastel_weights, scenario=paper, shield=mode)
    planner.reset(spec)
    states, actions, x = [start], [], start
    for _ in range(paper.horizon):
        proposal = planner.act(x)
        executed = paper.clamp(proposal)  # the actuators' rule of the runtime's loop
        planner.executed(executed)
        x = paper.step(x, executed)
        states.append(x)
        actions.append(executed)
    assert np.array_equal(np.array(states), r["states"])
    assert np.array_equal(np.array(actions), r["actions"])
    assert planner.model == "pastel" and planner.shield == mode and planner.spec == spec
    # One tick past the episode is refused.
    with pytest.raises(RuntimeError):
        planner.act(x)
    if mode == "repair":
        assert r["planned_rho"] is not None
    if mode != "off":
        assert set(planner.last_tick) == {"t", "proposed", "executed", "intervention", "correction"}
        assert planner.last_tick["t"] == paper.horizon - 1


def test_pact_and_a_fresh_episode_after_another(paper, pact_weights):
    start = paper.draw_start(0, 1)
    planner = pastel.Planner(pact_weights, scenario=paper)
    assert planner.model == "pact" and planner.last_tick is None
    first = []
    for _ in range(2):
        planner.reset(paper.specs["phi2"])
        x = start
        for _ in range(5):
            u = paper.clamp(planner.act(x))
            planner.executed(u)
            x = paper.step(x, u)
        first.append(x.tolist())
    assert first[0] == first[1]


@pytest.mark.skipif(not ROLLOUT_EXAMPLE.exists(), reason="the rollout example is not built")
@pytest.mark.parametrize("mode", MODES)
def test_the_same_records_as_the_rollout_example(paper, mode, tmp_path):
    spec_file = tmp_path / "phi1.stl"
    spec_file.write_text(paper.specs["phi1"])
    out = tmp_path / "records.json"
    subprocess.run([str(ROLLOUT_EXAMPLE), "--spec-file", str(spec_file), "--scenario", str(PAPER),
                    "--models", str(PAPER.parents[1] / "models"), "--n", "2", "--shield", mode,
                    "--threads", "1", "--json", str(out)], check=True, capture_output=True)
    records = json.loads(out.read_text())
    assert records
    for record in records:
        i = record["start_index"]
        # The example seeds guidance per start (`seed ^ i · 0x9E3779B97F4A7C15`).
        seed = (i * 0x9E3779B97F4A7C15) % 2**64
        r = pastel.rollout(PAPER.parents[1] / "models" / f"{record['model']}.pstw",
                           scenario=paper, spec=paper.specs["phi1"],
                           start=paper.draw_start(0, i), shield=mode, seed=seed)
        assert r["states"].tolist() == record["states"]
        assert r["actions"].tolist() == record["actions"]
        for key in ("model", "shield", "robustness", "satisfied", "invariant_violated",
                    "violations", "outside_bounds", "proposals_outside_box", "smoothness",
                    "shield_changed"):
            assert r[key] == record[key], key
        assert r["shield_mode"] == record.get("shield_mode")
        assert r["planned_rho"] == record.get("planned_rho")


def test_bad_starts_and_settings(paper, pastel_weights):
    spec = paper.specs["phi3"]
    for start, needle in (([11.0, 5.0, 0.0, 0.0], "leaves the state bounds"),
                          ([np.nan, 5.0, 0.0, 0.0], "not finite"),
                          ([5.0, 5.0, 0.0], "must hold 4 numbers")):
        with pytest.raises(ValueError, match=needle):
            pastel.rollout(pastel_weights, scenario=paper, spec=spec, start=start)
    for kwargs, needle in (({"shield": "saftey"}, "one of"), ({"candidates": 0}, "candidates"),
                           ({"sigma": -1.0}, "sigma"), ({"enough": float("nan")}, "enough"),
                           ({"repair_margin": 11.0}, "repair_margin"),
                           ({"disturbance": 2.0}, "disturbance")):
        with pytest.raises(ValueError, match=needle):
            pastel.rollout(pastel_weights, scenario=paper, spec=spec, start=[1, 1, 0, 0], **kwargs)
    with pytest.raises(pastel.SpecError, match="guidance needs bounded operators") as caught:
        pastel.rollout(pastel_weights, scenario=paper, spec="F[0,15] R1 & G !O1",
                       start=[1, 1, 0, 0], shield="guided")
    assert caught.value.column == len("F[0,15] R1 & ") + 1
    # The shield alone takes an unbounded invariant.
    r = pastel.rollout(pastel_weights, scenario=paper, spec="F[0,15] R1 & G !O1",
                       start=[1, 1, 0, 0], shield="safety")
    assert r["states"].shape == (31, 4)


def test_a_spec_the_model_cannot_plan_is_a_value_error_as_at_reset(paper, pastel_weights, tmp_path):
    # The loop reports a refused reset as "step 0"; it is the spec's problem (ValueError, as
    # Planner.reset raises), not a tick the policy refused (RuntimeError).
    for mode in MODES:
        with pytest.raises(ValueError, match="not finite"):
            pastel.rollout(pastel_weights, scenario=paper, spec="F[0,15] x > 1e308",
                           start=[1, 1, 0, 0], shield=mode)
    longer = tmp_path / "longer.toml"
    longer.write_text(PAPER.read_text().replace("horizon = 30", "horizon = 40"))
    longer = pastel.Scenario(longer)
    with pytest.raises(ValueError, match="the model plans at most") as caught:
        pastel.rollout(pastel_weights, scenario=longer, spec="F[0,15] R1", start=[1, 1, 0, 0])
    assert not str(caught.value).startswith("step 0")
    with pytest.raises(ValueError, match="the model plans at most"):
        pastel.Planner(pastel_weights, scenario=longer).reset("F[0,15] R1")
