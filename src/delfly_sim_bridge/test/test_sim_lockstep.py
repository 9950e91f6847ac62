"""The simulator's side of lockstep (sim.lockstep.LockstepWait): which answer ends a wait,
timeouts and late answers counted."""

import time

import pytest
from delfly_sim_bridge.sim.lockstep import LockstepWait

pytestmark = pytest.mark.unit


def test_only_an_answer_stamped_with_the_frame_or_later_ends_the_wait():
    wait = LockstepWait()
    wait.start(100)
    assert not wait.answered(99)  # an answer to an older frame
    assert wait.frame == 100 and wait.late_answers == 1
    assert wait.answered(100)
    assert wait.frame is None and wait.answers == 1
    assert not wait.answered(100)  # a repeat: counted as late, nothing waits
    assert wait.late_answers == 2


def test_a_wait_times_out_after_the_timeout_and_is_counted():
    wait = LockstepWait()
    assert not wait.timed_out(0.0)  # nothing waits
    wait.start(100)
    assert not wait.timed_out(60.0)
    time.sleep(0.02)
    assert wait.timed_out(0.01)
    assert wait.frame is None and wait.timeouts == 1
    figures = wait.figures()
    assert figures['lockstep_timeouts'] == 1 and figures['lockstep_answers'] == 0


def test_the_wait_figures_are_mean_and_longest_of_the_answered_waits():
    wait = LockstepWait()
    for frame in (1, 2):
        wait.start(frame)
        time.sleep(0.01)
        assert wait.answered(frame)
    figures = wait.figures()
    assert figures['lockstep_answers'] == 2
    assert float(figures['lockstep_wait_ms_mean']) >= 10.0
    assert float(figures['lockstep_wait_ms_max']) >= float(figures['lockstep_wait_ms_mean'])
