"""The Gaussian models' numbers on fixed seeds stay those recorded in ``tests/data/golden_models.json``.

The file was written by ``tests/golden_models.py`` before the models were put behind the factor-family
interface; the numbers were then bit-identical on the machine that recorded them. Across CPUs a BLAS may
round differently, so the comparison allows a relative 1e-9 (far below any change of the method).
"""

import json

import numpy as np
import pytest
from golden_models import PATH, compute


@pytest.fixture(scope="module")
def numbers():
    return compute()


def test_golden_numbers_unchanged(numbers):
    recorded = json.loads(PATH.read_text())
    assert sorted(numbers) == sorted(recorded)
    for name, values in recorded.items():
        np.testing.assert_allclose(numbers[name], values, rtol=1e-9, atol=1e-12, err_msg=name)
