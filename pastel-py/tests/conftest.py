"""Shared fixtures: the repository's committed models and scenarios, and the Rust tools'
builds when they are there (the comparisons with them are skipped otherwise)."""

from pathlib import Path

import pytest

import pastel

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"
PAPER = ROOT / "scenarios" / "paper.toml"
# Built by `cargo test --release --workspace --all-features`, which CI runs before these.
ROLLOUT_EXAMPLE = ROOT / "target" / "release" / "examples" / "rollout"
EXPORT_TOOL = ROOT / "target" / "release" / "pastel-export"


@pytest.fixture(scope="session")
def paper():
    return pastel.Scenario(PAPER)


@pytest.fixture(scope="session")
def pastel_weights():
    return MODELS / "pastel.pstw"


@pytest.fixture(scope="session")
def pact_weights():
    return MODELS / "pact.pstw"
