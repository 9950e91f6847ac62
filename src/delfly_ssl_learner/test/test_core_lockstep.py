"""The lockstep rules of the learning graph (core.lockstep): when the avoidance node answers
a frame, and the order in which the learner takes in a frame and its near collision."""

import pytest
from delfly_ssl_learner.core.lockstep import (
    FRAME,
    NEAR_COLLISION,
    AvoidanceInputOrder,
    LearnerInputOrder,
    LockstepAnswers,
    stamp_ns,
)

pytestmark = pytest.mark.unit

N1, N2, N3 = 100_000_000, 200_000_000, 300_000_000  # frames 0.1 s apart, ns


def test_a_frame_is_answered_once_both_chains_have_answered_it_in_either_order():
    answers = LockstepAnswers()
    assert answers.on_checked(N1) is None  # the range chain alone: not yet
    assert answers.on_vision(N1) == N1  # and the estimate: due, once
    assert answers.on_vision(N1) is None and answers.on_checked(N1) is None
    assert answers.on_vision(N2) is None  # the vision chain first this time
    assert answers.on_checked(N2) == N2
    assert answers.answers == 2 and answers.newest == N2


def test_a_frame_answered_late_by_one_chain_is_answered_at_the_older_stamp_once():
    answers = LockstepAnswers()
    answers.on_checked(N1)
    assert answers.on_checked(N2) is None  # the vision chain is still at nothing
    assert answers.on_vision(N2) == N2  # the newest both have: one answer, not two
    assert answers.on_vision(N1) is None  # an old one afterwards: nothing


def test_histograms_wait_for_their_odometry_and_near_collisions_for_their_frame():
    order: LearnerInputOrder[str, str] = LearnerInputOrder()
    assert order.on_frame(N1, 'h1') == []  # no odometry of frame 1 yet
    assert order.on_odom(N1) == [(FRAME, 'h1')]
    order.on_near_collision('nc1')  # arrives before its frame's check: held
    assert order.held == 1
    assert order.on_checked(N1) == [(NEAR_COLLISION, 'nc1')]  # its frame was taken in
    assert order.held == 0


def test_a_near_collision_before_its_frames_histograms_is_learned_after_them():
    order: LearnerInputOrder[str, str] = LearnerInputOrder()
    order.on_odom(N1)
    order.on_near_collision('nc1')
    assert order.on_checked(N1) == []  # frame 1's histograms not taken in yet
    assert order.on_frame(N1, 'h1') == [(FRAME, 'h1'), (NEAR_COLLISION, 'nc1')]


def test_a_frame_without_histograms_releases_its_near_collision():
    order: LearnerInputOrder[str, str] = LearnerInputOrder()
    order.on_near_collision('nc1')
    assert order.on_checked(N1) == []
    assert order.on_skipped(N1) == [(NEAR_COLLISION, 'nc1')]  # textons/skipped: no histograms


def test_held_inputs_come_out_in_stamp_order_frame_before_its_near_collision():
    order: LearnerInputOrder[str, str] = LearnerInputOrder()
    order.on_frame(N1, 'h1')
    order.on_near_collision('nc1')
    order.on_checked(N1)
    order.on_frame(N2, 'h2')
    order.on_near_collision('nc2')
    order.on_checked(N2)
    assert order.on_odom(N3) == [
        (FRAME, 'h1'),
        (NEAR_COLLISION, 'nc1'),
        (FRAME, 'h2'),
        (NEAR_COLLISION, 'nc2'),
    ]


def test_stamps_are_whole_nanoseconds():
    class Header:
        class stamp:  # noqa: N801 - the message's field name
            sec, nanosec = 12, 345_678_901

    assert stamp_ns(Header) == 12_345_678_901


def test_too_much_held_is_released_in_stamp_order_and_counted():
    # A graph whose odometry or proximity node is not in lockstep: nothing would release.
    order: LearnerInputOrder[str, str] = LearnerInputOrder(max_held=3)
    assert order.on_frame(N2, 'h2') == [] and order.on_frame(N1, 'h1') == []
    assert order.on_near_collision('nc') == []
    assert order.on_frame(N3, 'h3') == [
        (FRAME, 'h1'),
        (FRAME, 'h2'),
        (FRAME, 'h3'),
        (NEAR_COLLISION, 'nc'),
    ]
    assert order.overflows == 1 and order.held == 0


def test_the_avoidance_takes_a_frames_near_collision_before_its_estimates_at_its_answer():
    order: AvoidanceInputOrder[str] = AvoidanceInputOrder()
    order.on_estimates(N2, 'e2')  # the learner answered first
    order.on_near_collision(N2)
    order.on_estimates(N1, 'e1')  # a late one of the frame before
    order.on_estimates(N3, 'e3')  # the next frame's: not yet due
    assert order.held == 4
    assert order.due(N2) == [(FRAME, 'e1'), (NEAR_COLLISION, None), (FRAME, 'e2')]
    assert order.held == 1 and order.due(N2) == []
    assert order.due(N3) == [(FRAME, 'e3')] and order.held == 0
