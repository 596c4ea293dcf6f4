# Copyright 2026 modelerr_ros developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Shared fixtures: small models and seeded records."""

import os
from pathlib import Path

# one BLAS thread, as the modelerr command sets (see modelerr_ros/cli.py): the products in the
# tests are skinny and, on a machine shared with other work, BLAS threads spin against it.
# Effective only before numpy is first imported, so it comes before the imports below.
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

from modelerr_ros import cli  # noqa: E402
from modelerr_ros.core.model import model_from_dict  # noqa: E402
from modelerr_ros.core.records import make_record  # noqa: E402
from modelerr_ros.examples import f16  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

SMALL = {
    'name': 'small', 'dt': 0.1, 'states': ['x1', 'x2'], 'inputs': ['u1', 'u2'],
    'outputs': ['y1', 'y2'],
    'A': [[-0.5, 1.0], [-2.0, -0.8]], 'B': [[0.0, 0.3], [1.0, 0.2]],
    'C': [[1.0, 0.0], [0.4, 1.0]], 'D': [[0.0, 0.0], [0.1, 0.0]],
    'uncertain': [
        {'name': 'a11', 'matrix': 'A', 'row': 0, 'col': 0},
        {'name': 'a21', 'matrix': 'A', 'row': 'x2', 'col': 'x1'},
        {'name': 'b21', 'matrix': 'B', 'row': 'x2', 'col': 'u1'},
        {'name': 'c21', 'matrix': 'C', 'row': 'y2', 'col': 'x1'},
        {'name': 'd21', 'matrix': 'D', 'row': 'y2', 'col': 'u1'},
        {'name': 'd12', 'matrix': 'D', 'row': 'y1', 'col': 'u2', 'weight': 10.0},
    ],
}


@pytest.fixture
def small_dict():
    import copy
    return copy.deepcopy(SMALL)


@pytest.fixture
def small_model():
    return model_from_dict(SMALL)


def random_input(N, r, seed):
    rng = np.random.default_rng(seed)
    # piecewise-constant random levels, held 1-10 samples
    u = np.zeros((N, r))
    p = 0
    while p < N:
        k = int(rng.integers(1, 10))
        u[p:p + k] = rng.normal(size=r)
        p += k
    return u


@pytest.fixture
def small_record(small_model):
    N = 400
    u = random_input(N, small_model.r, seed=1)
    rng = np.random.default_rng(2)
    y = rng.normal(scale=0.01, size=(N, small_model.m))
    return make_record(small_model, np.arange(N) * small_model.dt, u, y, name='small')


def cut(rec, end):
    """Return ``rec`` up to and with the sample at ``end`` seconds (record time)."""
    from dataclasses import replace

    keep = rec.time <= end + 1e-9
    return replace(rec, time=rec.time[keep], u=rec.u[keep], y=rec.y[keep])


@pytest.fixture(scope='session')
def f16_observer_estimate():
    """
    Return the F-16 observer estimate of the comparison's five training flights.

    With the largest leave-one-flight-out margin: the healthy estimate the diagnosis, fault and
    rebaseline tests diagnose with (made once per session; an Estimate is frozen).
    """
    from modelerr_ros.comparison import flight, TRAIN_SEEDS
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.validate import cross_validate

    model = f16.f16_observer_model()
    train = [flight(s) for s in TRAIN_SEEDS]
    margin, _ = cross_validate(model, train, folds=len(train))
    return estimate(model, train).with_margin(margin)


@pytest.fixture(scope='session')
def f16_flight():
    model = f16.f16_model()
    rec, truth = f16.simulate(duration=500.0, seed=0, model=model)
    return model, rec, truth


@pytest.fixture(scope='session')
def f16_csv(tmp_path_factory):
    """
    Return ``make(seed, duration, noise=False, damage=None) -> Path`` of a simulated F-16 CSV.

    Each flight is written once per session by ``modelerr simulate f16`` run in-process (the
    same ``main`` and the same file as the command; the tests that check the command itself
    run it as a process), so the tests that only need a flight on disk share it instead of
    each starting an interpreter for it. The files are inputs: no test writes beside them.
    """
    folder = tmp_path_factory.mktemp('f16_csv')
    made: dict[tuple, Path] = {}

    def make(seed: int, duration: float, noise: bool = False, damage: str | None = None):
        key = (seed, float(duration), noise, damage)
        if key not in made:
            path = folder / f'f16-{len(made)}.csv'
            argv = ['simulate', 'f16', '-o', str(path), '--seed', str(seed), '--duration',
                    str(duration)] + (['--noise'] if noise else []) + (
                    ['--damage', damage] if damage else [])
            assert cli.main(argv) == 0, argv
            made[key] = path
        return made[key]
    return make


# test modules that start ROS 2 processes or bags without importing the helpers themselves
ROS_MODULES = {'test_mission'}


def pytest_configure(config):
    """Register ``slow``: the long end-to-end checks the quick run leaves out."""
    config.addinivalue_line(
        'markers', 'slow: a long end-to-end check (Dask cluster, the README commands, F-16 '
        'statistics over many flights, the whole-tree lint); the full run includes it, '
        "-m 'not ros and not slow' leaves it out")


def pytest_collection_modifyitems(config, items):
    """Mark every test that needs rclpy and DDS ``ros`` (``-m 'not ros'`` runs the rest)."""
    for item in items:
        mod = getattr(item, 'module', None)
        if mod is None:
            continue
        if mod.__name__ in ROS_MODULES or any(
                getattr(v, '__module__', None) == 'ros_helpers' for v in vars(mod).values()):
            item.add_marker(pytest.mark.ros)
