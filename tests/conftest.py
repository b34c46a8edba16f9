"""Shared pytest fixtures."""

import gc
import warnings

import pytest
from amaranth.hdl import UnusedElaboratable


@pytest.fixture
def refused():
    """``refused(make, match)``: ``make()`` raises ValueError matching ``match``. The
    half-built component it leaves is collected here, so Amaranth does not warn at exit
    that it was never elaborated."""

    def check(make, match: str) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnusedElaboratable)
            with pytest.raises(ValueError, match=match):
                make()
            gc.collect()

    return check
