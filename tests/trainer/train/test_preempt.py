"""SIGTERM/SIGINT: noted during the steps, raised at once elsewhere or when repeated."""

from __future__ import annotations

import os
import signal

import pytest

from trainer.train.preempt import Interrupted, StopRequest, stop_signals


def test_a_signal_during_the_steps_is_noted_and_a_second_one_raises():
    before = signal.getsignal(signal.SIGTERM)
    with stop_signals() as req, req.deferred():
        os.kill(os.getpid(), signal.SIGTERM)
        assert req.signum == signal.SIGTERM  # handled synchronously in the main thread
        with pytest.raises(Interrupted) as e:
            os.kill(os.getpid(), signal.SIGINT)
        assert e.value.signum == signal.SIGINT and e.value.step is None
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def test_a_signal_outside_the_steps_raises_at_once():
    with stop_signals(), pytest.raises(Interrupted) as e:
        os.kill(os.getpid(), signal.SIGTERM)
    assert e.value.exit_code == 143
    assert "nothing new saved" in e.value.line()


def test_the_line_names_the_saved_step():
    e = Interrupted(signal.SIGTERM, 7)
    assert isinstance(e, KeyboardInterrupt)
    assert e.line() == "interrupted by SIGTERM: checkpoint saved at step 7; continue with --resume"
    assert StopRequest().signum is None
