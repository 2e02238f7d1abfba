"""Fixtures of the MAVLink vehicle tests; the bench itself is mavlink_bench.py beside this file.

With --import-mode=importlib the folder is not on sys.path; conftest.py is imported before
the test modules beside it, so putting the folder on the path here lets them import the bench.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def bench():
    from mavlink_bench import Bench

    return Bench()
