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

"""
All errors raised by the modelerr core.

Every error message names the thing that is wrong and how to fix it. Shape and value errors
subclass :class:`ValueError` so that callers that only know Python's built-ins still catch them.
"""


class ModelerrError(Exception):
    """Base class of every error this package raises on bad input."""


class ModelError(ModelerrError, ValueError):
    """The model file or model matrices are invalid (shape, names, values, stability)."""


class ShapeError(ModelError):
    """
    A matrix has the wrong shape.

    Parameters
    ----------
    what : str
        Name of the matrix, e.g. ``'B'``.
    expected : tuple
        Expected shape.
    found : tuple
        Shape found.
    hint : str, optional
        How to fix it.

    """

    def __init__(self, what: str, expected: tuple, found: tuple, hint: str = '') -> None:
        self.what = what
        self.expected = tuple(expected)
        self.found = tuple(found)
        msg = f'{what} has shape {self.found}, expected {self.expected}'
        if hint:
            msg += f': {hint}'
        super().__init__(msg)


class DataError(ModelerrError, ValueError):
    """A data record (CSV rows, samples) is invalid."""


class EstimateError(ModelerrError, ValueError):
    """An estimate file is invalid or does not belong to the given model."""


class InfeasibleError(ModelerrError, ValueError):
    """The tolerance LP cannot be satisfied (a residual no parameter can explain)."""


class SolverError(ModelerrError, RuntimeError):
    """The LP or least-squares solver failed for a reason other than bad input."""


class UsageError(ModelerrError, ValueError):
    """A bad command-line or parameter value."""
