"""Type stubs of the extension module `pastel._pastel` (re-exported by `pastel`)."""

import os
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple, Union, final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "__version__",
    "SpecError",
    "WeightsError",
    "ScenarioError",
    "parse",
    "Formula",
    "Monitor",
    "Verdict",
    "Scenario",
    "spec_tokens",
    "Planner",
    "rollout",
]

__version__: str

_Path = Union[str, "os.PathLike[str]"]
_Shield = Literal["off", "safety", "guided", "repair"]

class SpecError(ValueError):
    """A spec that does not parse, or that this use cannot take."""

    offset: Optional[int]
    """Byte of the spec's text where the problem is (None for the whole spec)."""
    line: Optional[int]
    """1-based line of `offset`."""
    column: Optional[int]
    """1-based column of `offset`, in characters."""

class WeightsError(ValueError):
    """A file that is not a PASTEL weight file (.pstw)."""

class ScenarioError(ValueError):
    """A scenario file that is not a valid scenario (the message names the field)."""

def parse(text: str, channels: Sequence[str]) -> Formula:
    """Parses `text` against `channels`, one name per column of the samples."""

@final
class Formula:
    """A parsed spec; immutable."""

    @property
    def horizon(self) -> int:
        """hor(φ): ρ(φ, t) is defined for t = 0 .. n − 1 − horizon."""
    @property
    def channels(self) -> List[str]: ...
    @property
    def text(self) -> str:
        """The text as it was given."""
    def robustness(self, samples: ArrayLike) -> NDArray[np.float64]:
        """ρ(φ, t) for every defined t, from samples [n, channels].

        Aligned C-contiguous float64 is read in place when no other Python thread runs;
        otherwise NumPy copies the samples first and the GIL is released."""
    def satisfied(self, samples: ArrayLike) -> bool:
        """ρ(φ, 0) > 0."""
    def __str__(self) -> str:
        """The canonical text."""
    def __copy__(self) -> Formula:
        """The formula itself (immutable)."""
    def __deepcopy__(self, memo: Any, /) -> Formula:
        """The formula itself (immutable)."""

@final
class Verdict:
    """What one Monitor.push learned."""

    @property
    def step(self) -> int: ...
    @property
    def time(self) -> Optional[int]:
        """The t of the value newly determined (step − horizon), or None."""
    @property
    def robustness(self) -> Optional[float]:
        """ρ(φ, time), or None."""
    @property
    def lower(self) -> float:
        """Lower bound on ρ(φ, 0) so far."""
    @property
    def upper(self) -> float:
        """Upper bound on ρ(φ, 0) so far."""
    @property
    def secured(self) -> bool:
        """lower > 0."""
    @property
    def lost(self) -> bool:
        """upper <= 0."""

@final
class Monitor:
    """The online monitor of a formula, one sample at a time, in fixed memory."""

    def __new__(cls, formula: Formula) -> Monitor: ...
    def push(self, sample: ArrayLike) -> Verdict:
        """Takes the next sample, one value per channel."""
    def push_many(self, samples: ArrayLike) -> Dict[str, NDArray[Any]]:
        """Pushes every row; `time`, `robustness` (newly determined), `lower`, `upper` (per row)."""
    def reset(self) -> None: ...
    @property
    def steps(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def bounds(self) -> Tuple[float, float]:
        """(lower, upper) on ρ(φ, 0) given the samples so far."""
    @property
    def channels(self) -> List[str]: ...

@final
class Scenario:
    """A scenario file: the robot, the named regions, the scenario's specs."""

    def __new__(cls, path: _Path) -> Scenario: ...
    @property
    def path(self) -> Path: ...
    @property
    def horizon(self) -> int:
        """Ticks of an episode."""
    @property
    def specs(self) -> Dict[str, str]: ...
    @property
    def regions(self) -> Dict[str, Tuple[float, float, float, float]]:
        """name → (x0, x1, y0, y1)."""
    @property
    def channels(self) -> List[str]:
        """x, y, vx, vy, ux, uy."""
    @property
    def state_bounds(self) -> List[Tuple[float, float]]: ...
    @property
    def action_bounds(self) -> List[Tuple[float, float]]: ...
    def step(self, state: ArrayLike, action: ArrayLike) -> NDArray[np.float64]:
        """The next state under the runtime's dynamics (ValueError for a non-finite input)."""
    def clamp(self, action: ArrayLike) -> NDArray[np.float64]:
        """The action clamped into the actuator box."""
    def draw_start(self, seed: int = 0, i: int = 0) -> NDArray[np.float64]:
        """Rollout i's initial state for seed, as the rollout example draws it."""

def spec_tokens(
    text: str, *, scenario: Union[Scenario, _Path], rows: int = 64
) -> Dict[str, NDArray[Any]]:
    """The inputs of pastel-spec.onnx: spec_tokens, spec_padding, spec_adjacency."""

@final
class Planner:
    """A trained PASTEL or PACT model as a closed-loop controller."""

    def __new__(
        cls,
        weights: Union[_Path, bytes],
        *,
        scenario: Union[Scenario, _Path],
        shield: _Shield = "off",
        candidates: int = 2,
        sigma: float = 0.2,
        enough: float = 0.25,
        seed: int = 0,
        repair_first: int = 200,
        repair_tick: int = 20,
        repair_margin: float = 0.25,
        reimagine: bool = False,
        disturbance: float = 0.0,
    ) -> Planner: ...
    def reset(self, spec: str) -> None:
        """Starts an episode of `spec`."""
    def act(self, state: ArrayLike) -> NDArray[np.float64]:
        """The action (ux, uy) at the measured state (x, y, vx, vy)."""
    def executed(self, action: ArrayLike) -> None:
        """The action the actuators executed after the last act."""
    @property
    def last_tick(self) -> Optional[Dict[str, Any]]:
        """What the shield did at the last tick."""
    @property
    def model(self) -> Literal["pastel", "pact"]: ...
    @property
    def shield(self) -> _Shield: ...
    @property
    def spec(self) -> Optional[str]: ...
    @property
    def scenario(self) -> Scenario: ...

def rollout(
    weights: Union[_Path, bytes],
    *,
    scenario: Union[Scenario, _Path],
    spec: str,
    start: ArrayLike,
    shield: _Shield = "off",
    candidates: int = 2,
    sigma: float = 0.2,
    enough: float = 0.25,
    seed: int = 0,
    repair_first: int = 200,
    repair_tick: int = 20,
    repair_margin: float = 0.25,
    reimagine: bool = False,
    disturbance: float = 0.0,
) -> Dict[str, Any]:
    """One closed-loop episode, judged: the rollout example's record as a dict."""
