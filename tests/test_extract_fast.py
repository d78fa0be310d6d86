"""Extraction's deferred scikit-learn (the devkit imports it for map rendering only): no cost
when a build opens a source, and every later use of sklearn gets the real modules."""

from __future__ import annotations

import subprocess
import sys

_PROBE = r"""
import sys
from moral_bench.builders import extract
extract._defer_sklearn()
import nuscenes.nuscenes as devkit
assert "sklearn.base" not in sys.modules  # nothing of scikit-learn executed by the devkit import
{use}
"""


def _run(use: str) -> str:
    child = subprocess.run(
        [sys.executable, "-c", _PROBE.format(use=use)], capture_output=True, text=True, timeout=120
    )
    assert child.returncode == 0, child.stderr[-3000:]
    return child.stdout.strip()


def test_devkit_reference_reaches_real_sklearn():
    out = _run(
        "import numpy as np\n"
        "d = devkit.sklearn.metrics.pairwise.euclidean_distances(np.array([[0.0, 0.0], [3.0, 4.0]]))\n"
        "print(d[0, 1], type(sys.modules['sklearn']).__name__, type(sys.modules['sklearn.metrics']).__name__)"
    )
    assert out == "5.0 module module"  # sqrt(3^2 + 4^2); the stand-ins replaced by the real modules


def test_later_imports_get_real_modules():
    out = _run(
        "from sklearn.linear_model import LinearRegression\n"
        "import sklearn, sklearn.metrics\n"
        "print(LinearRegression.__module__, sklearn.metrics.f1_score([1, 0], [1, 0]))"
    )
    assert out == "sklearn.linear_model._base 1.0"


def test_skipped_when_sklearn_already_imported():
    child = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sklearn, sys\nfrom moral_bench.builders import extract\nextract._defer_sklearn()\n"
            "print(type(sys.modules['sklearn']).__name__)",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, child.stderr[-3000:]
    assert child.stdout.strip() == "module"
