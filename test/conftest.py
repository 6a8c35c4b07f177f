"""Shared fixtures: the default model, its trees and seeded random states."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from biped_sim.model import load  # noqa: E402
from biped_sim.tree import Root  # noqa: E402

ALL_ROOTS = [Root(side=s, pivot=p) for s in ("left", "right") for p in ("toe", "heel")]


@pytest.fixture(scope="session")
def model():
    return load()


@pytest.fixture(scope="session")
def tree(model):
    return model.tree(side="left", pivot="toe")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_state(rng, n=18, q_scale=0.5, qd_scale=1.0):
    return rng.normal(size=n) * q_scale, rng.normal(size=n) * qd_scale
