"""Fixtures of the integration tests (helpers: twinlib.py)."""

import pytest

from twinlib import Twin


@pytest.fixture
def twin(tmp_path):
    t = Twin(tmp_path)
    try:
        t.start_router()
        yield t
    finally:
        t.close()
