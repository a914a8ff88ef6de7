"""Fixtures shared by test modules."""

from __future__ import annotations

import signal

import pytest

# torch (triton) and torchvision must load before the simulator's renderer makes its EGL context: the
# other order segfaults with llvmpipe. Loading them here makes any selection and order of tests safe.
import panovine.policy.training  # noqa: F401


@pytest.fixture
def ctrl_c():
    """SIGINT works as Ctrl-C at a terminal, in this process and in the processes it starts meanwhile.

    A shell without job control (a CI script, `make test &`) starts a background job with SIGINT ignored,
    and an ignored signal stays ignored through fork and exec: Python then installs no KeyboardInterrupt
    handler, and a test that sends SIGINT would wait for an exit that never comes. A handled signal is
    reset to the default on exec, so a child started while this handler is in place gets Python's own."""
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    if before is not None:  # None: a handler not set from Python, which cannot be put back
        signal.signal(signal.SIGINT, before)
