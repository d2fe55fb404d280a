"""PASTEL-rs from Python: the STL core, the spec tokens and the planner.

- ``parse(text, channels)`` → ``Formula``: ``horizon``, ``str()`` (the canonical text),
  ``robustness(samples)`` (ρ(φ, t) for every defined t, from a NumPy array), ``satisfied``.
- ``Monitor(formula)``: ``push(sample)`` → ``Verdict``, ``push_many``, ``reset``.
- ``Scenario(path)``: a scenario file (the robot, the regions, the specs).
- ``spec_tokens(text, scenario=...)``: the inputs of the ONNX spec encoder.
- ``Planner(weights, scenario=...)``: ``reset(spec)``, ``act(state)``, ``executed(action)``.
- ``rollout(weights, scenario=..., spec=..., start=...)``: one closed-loop episode, judged.

Errors: ``SpecError`` (a ``ValueError`` with ``offset``, ``line``, ``column``),
``WeightsError`` and ``ScenarioError`` (``ValueError``\\ s), ``OSError`` for files that
cannot be read. See docs/python.md.
"""

from ._pastel import (
    Formula,
    Monitor,
    Planner,
    Scenario,
    ScenarioError,
    SpecError,
    Verdict,
    WeightsError,
    __version__,
    parse,
    rollout,
    spec_tokens,
)

__all__ = [
    "Formula",
    "Monitor",
    "Planner",
    "Scenario",
    "ScenarioError",
    "SpecError",
    "Verdict",
    "WeightsError",
    "__version__",
    "parse",
    "rollout",
    "spec_tokens",
]
