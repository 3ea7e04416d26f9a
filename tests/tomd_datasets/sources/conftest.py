from __future__ import annotations

import pytest
from bagkit import make_events, write_bag


@pytest.fixture
def events():
    return make_events()


@pytest.fixture
def bag(tmp_path, events):
    return write_bag(tmp_path / "seq.bag", events)
