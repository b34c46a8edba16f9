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
