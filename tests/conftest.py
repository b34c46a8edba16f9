"""Shared pytest fixtures."""

import gc
import re
import warnings

import pytest
from amaranth.hdl import UnusedElaboratable


@pytest.fixture
def refused():
    """``refused(make, message)``: ``make()`` raises ValueError with exactly ``message``.
    The half-built component it leaves is collected here, so Amaranth does not warn at
    exit that it was never elaborated."""

    def check(make, message: str) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnusedElaboratable)
            with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
                make()
            gc.collect()

    return check


@pytest.fixture
def unused():
    """Components a test builds and never elaborates: collected here, so Amaranth does
    not warn at exit that they were never elaborated."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnusedElaboratable)
        yield
        gc.collect()


def pytest_collection_modifyitems(session, config, items):
    """Run the tests marked slow (the board builds, the long simulations) first, in
    their collected order: with pytest-xdist's work stealing the minutes-long ones then
    overlap the many short ones instead of finishing alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
