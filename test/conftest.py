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


# The model card's first guesses for the open choices (the defaults before `biped search`
# chose the current ones).  Tests whose scenario was built on them pin them explicitly,
# so that a change of the chosen defaults does not change what they exercise.
FIRST_GUESS = dict(
    q8_axis="roll", foot_length=0.26, ankle_offset=0.06, psi_point="head_top", psi_reference="contact_point",
    psi_reference_offset=0.0, psi_axes="world_parallel", psi_reference_slide_time=0.0, sign_t2=1, sign_t3=1,
    sign_t5=1, sign_t6=1, sign_t7=1, sign_w8=1, knee_stop=None, ankle_range=None, waist_range=None,
    stop_model="constraint", stop_stiffness=2000.0, stop_damping=20.0, exchange_requires_airborne=True,
    min_step_time=0.0, initial_free_hip=0.25, initial_free_knee=-0.3, initial_free_ankle=0.0, initial_lean=0.0)


@pytest.fixture(scope="session")
def first_guess_model():
    from biped_sim.config import with_choices
    from biped_sim.model import model_from_config
    return model_from_config(with_choices(load().config, **FIRST_GUESS))
