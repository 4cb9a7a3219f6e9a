"""RL-test fixtures (helpers live in rl_helpers.py)."""

from __future__ import annotations

import pytest
from rl_helpers import fresh_model


@pytest.fixture
def model():
    return fresh_model()


@pytest.fixture
def fitted_model():
    return fresh_model("loose")
