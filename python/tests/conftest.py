"""Shared fixtures: the repository root and the committed selector-core fixture."""

import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def core() -> dict:
    """What selector-core gives (host-harness/tests/python_fixtures.rs)."""
    return json.loads((ROOT / "python/tests/fixtures/selector_core.json").read_text())
