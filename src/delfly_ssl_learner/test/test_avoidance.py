"""Unit tests of the avoidance rules (core.avoidance), one or more per rule; no ROS."""

import math

import pytest
from delfly_ssl_learner.core.avoidance import (
    BEHAVIOUR_EVASIVE_TURN,
    BEHAVIOUR_STRAIGHT,
    BEHAVIOUR_VISION_TURN,
    MODE_PROXIMITY_ONLY,
    MODE_VISION,
    AvoidanceConfig,
    AvoidanceConfigError,
    AvoidanceController,
    RegionEstimate,
)
from delfly_ssl_learner.core.avoidance import PAPER_THRESHOLDS as CORE_PAPER_THRESHOLDS
from delfly_ssl_learner.core.errors import ConfigurationError

pytestmark = pytest.mark.unit

NAN = math.nan


def estimates(front: float = NAN, left: float = NAN, raw_front: float | None = None) -> dict:
    """Filtered values as given; raw values default to the same."""
    return {
        'front': RegionEstimate(
            distance=front if raw_front is None else raw_front, distance_filtered=front
        ),
        'left': RegionEstimate(distance=left, distance_filtered=left),
    }


# The logic tests use the paper's flight thresholds (1.2 m front, 1.5 m left), not the
# measured defaults, so their numbers read against the paper.
PAPER_THRESHOLDS = {'front_threshold': 1.2, 'left_threshold': 1.5}


def vision_controller(**changes) -> AvoidanceController:
    return AvoidanceController(
        AvoidanceConfig(vision_start_time=0.0, **{**PAPER_THRESHOLDS, **changes})
    )


def run(controller: AvoidanceController, start: float, stop: float, dt: float = 0.1) -> list:
    commands = []
    steps = round((stop - start) / dt)
    for i in range(steps):
        commands.append(controller.update(start + i * dt))
    return commands


# -- configuration ---------------------------------------------------------------------------


def test_defaults_are_the_measured_values_and_the_papers_a_preset():
    config = AvoidanceConfig()
    assert config.forward_speed == 0.55
    # The measured 1.5 m / 1.8 m thresholds (the paper's 1.2 m turns too late with k-NN
    # estimates: docs/results.md); the turn rate (not in the paper) is measured.
    assert (config.front_threshold, config.left_threshold) == (1.5, 1.8)
    assert config.vision_turn_rate == 1.5
    assert CORE_PAPER_THRESHOLDS == (1.2, 1.5)
    assert config.vision_start_time == -1.0


@pytest.mark.parametrize(
    'changes',
    [
        {'forward_speed': -0.1},
        {'forward_speed': math.nan},
        {'front_threshold': 0.0},
        {'left_threshold': math.inf},
        {'vision_turn_rate': 0.0},
        {'estimate_timeout': -1.0},
        {'evasive_angle_min': 200.0, 'evasive_angle_max': 100.0},
        {'evasive_angle_max': 400.0},
        {'vision_start_time': -2.0},
        {'evasive_direction': 'up'},
        {'estimate_source': 'median'},
        {'vision_start_reference': 'wall'},
        {'front_region': ''},
    ],
)
def test_bad_configuration_is_refused_with_a_named_error(changes):
    with pytest.raises(AvoidanceConfigError) as info:
        AvoidanceController(AvoidanceConfig(**changes))
    assert isinstance(info.value, ConfigurationError)
    assert next(iter(changes)) in str(info.value)


def test_from_mapping_ignores_unknown_keys_and_validates():
    config = AvoidanceConfig.from_mapping({'forward_speed': 0.4, 'rate': 10.0})
    assert config.forward_speed == 0.4
    with pytest.raises(AvoidanceConfigError):
        AvoidanceConfig.from_mapping({'front_threshold': -1.0})


# -- proximity-only mode ---------------------------------------------------------------------


def test_proximity_only_flies_straight_at_forward_speed():
    controller = AvoidanceController()
    for command in run(controller, 0.0, 5.0):
        assert (command.linear_x, command.angular_z) == (0.55, 0.0)
        assert command.behaviour == BEHAVIOUR_STRAIGHT
    assert controller.status().mode == MODE_PROXIMITY_ONLY


def test_proximity_only_ignores_estimates_even_when_close():
    controller = AvoidanceController()
    controller.observe_estimates(0.0, estimates(0.3, 0.3))
    assert controller.update(0.1).behaviour == BEHAVIOUR_STRAIGHT


def test_near_collision_turns_by_an_angle_within_the_limits_then_straight():
    config = AvoidanceConfig(evasive_angle_min=120.0, evasive_angle_max=120.0)
    controller = AvoidanceController(config)
    controller.update(0.0)
    controller.observe_near_collision(1.0)
    dt = 0.01
    commands = run(controller, 1.0, 4.0, dt)
    turning = [c for c in commands if c.behaviour == BEHAVIOUR_EVASIVE_TURN]
    turned = sum(abs(c.angular_z) for c in turning) * dt
    assert turned == pytest.approx(math.radians(120.0), abs=config.evasive_turn_rate * dt * 1.01)
    assert all(c.linear_x == config.evasive_speed for c in turning)
    assert len({c.angular_z for c in turning}) == 1
    assert commands[-1].behaviour == BEHAVIOUR_STRAIGHT
    assert commands[-1].linear_x == config.forward_speed


def test_random_direction_and_angle_are_reproducible_with_a_seed():
    def turns(seed: int) -> list:
        controller = AvoidanceController(AvoidanceConfig(seed=seed))
        result = []
        for i in range(20):
            t = 10.0 * i
            controller.observe_near_collision(t)
            result.append(
                (controller.update(t).angular_z, round(controller.status().turn_remaining, 9))
            )
        return result

    first = turns(7)
    assert first == turns(7)
    assert first != turns(8)
    signs = {math.copysign(1.0, rate) for rate, _ in first}
    assert signs == {1.0, -1.0}  # both directions occur
    rate = AvoidanceConfig().evasive_turn_rate
    for _, remaining in first:
        assert math.radians(90.0) / rate - 1e-9 <= remaining <= math.radians(180.0) / rate + 1e-9


@pytest.mark.parametrize(
    ('direction', 'expected'),
    [('alternate', [1, -1, 1, -1]), ('left', [1, 1, 1, 1]), ('right', [-1, -1, -1, -1])],
)
def test_direction_modes(direction, expected):
    controller = AvoidanceController(AvoidanceConfig(evasive_direction=direction))
    signs = []
    for i in range(4):
        t = 10.0 * i
        controller.observe_near_collision(t)
        signs.append(int(math.copysign(1, controller.update(t).angular_z)))
    assert signs == expected


def evasive_sign(
    direction: str, front: float, left: float, vision_from: float = 0.0, seed: int = 0
) -> int:
    """The side (left +1) of the evasive turn at a near collision right after estimates."""
    controller = AvoidanceController(
        AvoidanceConfig(evasive_direction=direction, vision_start_time=vision_from, seed=seed)
    )
    controller.update(0.0)
    controller.observe_estimates(0.05, estimates(front, left))
    controller.observe_near_collision(0.1)
    return int(math.copysign(1, controller.update(0.1).angular_z))


def test_open_side_turns_where_vision_sees_space_and_falls_back_to_random():
    def sign_after(front: float, left: float, vision_from: float = 0.0, seed: int = 0) -> int:
        return evasive_sign('open_side', front, left, vision_from, seed)

    assert sign_after(front=0.5, left=2.0) == 1  # the wall ahead, open on the left: left
    assert sign_after(front=2.0, left=0.6) == -1  # something near on the left: right
    # Within the margin, unknown, or before vision is on: the seeded random side.
    for front, left, vision_from in ((1.0, 1.1, 0.0), (NAN, 2.0, 0.0), (0.5, 2.0, 50.0)):
        sides = {sign_after(front, left, vision_from, seed) for seed in range(12)}
        assert sides == {-1, 1}, (front, left, vision_from)


def test_seen_side_turns_left_unless_vision_sees_something_near_there():
    def sign_after(front: float, left: float, vision_from: float = 0.0, seed: int = 0) -> int:
        return evasive_sign('seen_side', front, left, vision_from, seed)

    # Vision saw nothing near (the obstacle on the blind right), or the wall ahead: left.
    for front, left in ((3.4, 2.2), (2.0, 1.9), (0.5, 2.0), (NAN, NAN), (NAN, 2.5)):
        assert sign_after(front, left) == 1, (front, left)
    # Something near on the left (below left_threshold and nearer than the front): right.
    assert sign_after(front=2.0, left=0.6) == -1
    assert sign_after(front=NAN, left=0.6) == -1
    assert sign_after(front=0.5, left=1.0) == 1  # nearer ahead than on the left: left
    # Before vision is on: the seeded random side.
    sides = {sign_after(3.0, 0.6, vision_from=50.0, seed=seed) for seed in range(12)}
    assert sides == {-1, 1}


def test_a_vision_turn_turns_on_its_extra_angle_once_the_estimates_clear():
    controller = vision_controller(vision_turn_extra_deg=45.0, vision_turn_rate=1.5)
    controller.update(0.0)
    controller.observe_estimates(0.0, estimates(front=0.8, left=3.0))
    assert controller.update(0.1).behaviour == 'vision_turn'
    controller.observe_estimates(0.2, estimates(front=3.0, left=3.0))  # clear now
    extra = []
    for i in range(3, 20):
        t = i / 10
        controller.observe_estimates(t, estimates(front=3.0, left=3.0))
        extra.append(controller.update(t))
    turning = [c for c in extra if c.behaviour == 'vision_turn']
    # 45 degrees at 1.5 rad/s: about 0.52 s, five or six updates at 10 Hz, the same side.
    assert len(turning) in (5, 6) and all(c.angular_z == 1.5 for c in turning)
    assert extra[-1].behaviour == 'straight'
    assert controller.counters.vision_turn_extra_updates == len(turning)
    # A near collision takes over and ends the extra turn; none without the setting.
    controller.observe_estimates(2.0, estimates(front=0.8, left=3.0))
    controller.update(2.0)
    controller.observe_near_collision(2.05)
    controller.observe_estimates(2.1, estimates(front=3.0, left=3.0))
    assert controller.update(2.1).behaviour == 'evasive_turn'
    plain = vision_controller(vision_turn_extra_deg=0.0)
    plain.update(0.0)
    plain.observe_estimates(0.0, estimates(front=0.8, left=3.0))
    plain.update(0.1)
    plain.observe_estimates(0.2, estimates(front=3.0, left=3.0))
    assert plain.update(0.2).behaviour == 'straight'
    with pytest.raises(AvoidanceConfigError, match='vision_turn_extra_deg'):
        AvoidanceConfig(vision_turn_extra_deg=-5.0).validate()


def test_a_vision_turn_flies_at_its_share_of_the_speed_and_straight_flight_at_full():
    controller = vision_controller(vision_turn_speed_factor=0.5, vision_turn_extra_deg=0.0)
    controller.update(0.0)
    controller.observe_estimates(0.0, estimates(front=0.8, left=3.0))
    turn = controller.update(0.1)
    assert turn.behaviour == 'vision_turn' and turn.linear_x == pytest.approx(0.275)
    controller.observe_estimates(0.2, estimates(front=3.0, left=3.0))
    straight = controller.update(0.2)
    assert straight.behaviour == 'straight' and straight.linear_x == pytest.approx(0.55)
    paper = vision_controller()  # 1: the paper's vision turn, at the straight flight speed
    paper.observe_estimates(0.0, estimates(front=0.8, left=3.0))
    assert paper.update(0.1).linear_x == pytest.approx(0.55)
    for bad in (0.0, -0.5, 1.5, math.nan):
        with pytest.raises(AvoidanceConfigError, match='vision_turn_speed_factor'):
            AvoidanceConfig(vision_turn_speed_factor=bad).validate()


def test_without_the_proximity_reflex_vision_alone_steers_once_it_is_on():
    controller = AvoidanceController(
        AvoidanceConfig(proximity_reflex=False, vision_start_time=5.0)
    )
    controller.update(0.0)
    controller.observe_near_collision(1.0)  # before vision: the evasive turn as ever
    assert controller.update(1.0).behaviour == 'evasive_turn'
    controller.update(20.0)
    controller.observe_estimates(20.0, estimates(3.0, 3.0))
    controller.observe_near_collision(20.1)  # vision on, estimates fresh: counted, no turn
    assert controller.update(20.1).behaviour == 'straight'
    assert controller.counters.near_collisions_without_reflex == 1
    controller.observe_near_collision(30.0)  # estimates stale: the reflex is back
    assert controller.update(30.0).behaviour == 'evasive_turn'


def test_the_nearer_source_takes_the_nearer_of_raw_and_filtered():
    from delfly_ssl_learner.core.avoidance import estimate_value

    assert estimate_value(RegionEstimate(distance=0.7, distance_filtered=2.2), 'nearer') == 0.7
    assert estimate_value(RegionEstimate(distance=2.5, distance_filtered=1.1), 'nearer') == 1.1
    assert estimate_value(RegionEstimate(distance=NAN, distance_filtered=1.1), 'nearer') == 1.1
    assert math.isnan(estimate_value(RegionEstimate(), 'nearer'))
    controller = vision_controller(estimate_source='nearer')
    controller.update(0.0)
    controller.observe_estimates(0.1, estimates(front=2.2, left=3.0, raw_front=0.7))
    assert controller.update(0.1).behaviour == 'vision_turn'  # the raw one reads near


def test_near_collision_during_a_turn_extends_it_in_the_same_direction():
    config = AvoidanceConfig(evasive_angle_min=90.0, evasive_angle_max=90.0)
    controller = AvoidanceController(config)
    controller.observe_near_collision(0.0)
    first = controller.update(0.5).angular_z
    controller.observe_near_collision(0.5)
    duration = math.radians(90.0) / config.evasive_turn_rate
    assert controller.update(0.5 + duration - 0.05).angular_z == first
    assert controller.update(0.5 + duration + 0.05).behaviour == BEHAVIOUR_STRAIGHT
    assert controller.counters.evasive_turns == 1
    assert controller.counters.near_collisions_during_turn == 1


# -- vision mode -----------------------------------------------------------------------------


def test_vision_turns_left_when_front_is_below_its_threshold():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=1.1, left=3.0))
    command = controller.update(0.1)
    assert command.behaviour == BEHAVIOUR_VISION_TURN
    assert command.angular_z == controller.config.vision_turn_rate > 0
    assert command.linear_x == controller.config.forward_speed


def test_vision_turns_left_when_left_is_below_its_larger_threshold():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=3.0, left=1.4))  # 1.4 > front threshold
    assert controller.update(0.1).behaviour == BEHAVIOUR_VISION_TURN


def test_vision_flies_straight_when_both_are_clear():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=1.3, left=1.6))
    command = controller.update(0.1)
    assert (command.linear_x, command.angular_z, command.behaviour) == (
        0.55,
        0.0,
        BEHAVIOUR_STRAIGHT,
    )
    assert controller.status().mode == MODE_VISION


def test_near_collision_has_priority_over_vision():
    controller = vision_controller(evasive_direction='right')
    controller.observe_estimates(0.0, estimates(front=0.8, left=0.8))
    controller.observe_near_collision(0.0)
    command = controller.update(0.1)
    assert command.behaviour == BEHAVIOUR_EVASIVE_TURN
    assert command.angular_z < 0


def test_nan_estimates_behave_as_proximity_only():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(NAN, NAN))
    command = controller.update(0.1)
    assert (command.linear_x, command.angular_z) == (0.55, 0.0)
    status = controller.status()
    assert not status.vision_informed and not status.estimates_stale
    assert controller.counters.uninformed_updates == 1
    controller.observe_near_collision(0.2)
    assert controller.update(0.3).behaviour == BEHAVIOUR_EVASIVE_TURN


def test_one_nan_region_does_not_hide_the_other():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=NAN, left=1.0))
    assert controller.update(0.1).behaviour == BEHAVIOUR_VISION_TURN


def test_missing_and_negative_regions_are_counted_and_ignored():
    controller = vision_controller()
    controller.observe_estimates(
        0.0, {'left': RegionEstimate(distance=-1.0, distance_filtered=-1.0)}
    )
    assert controller.update(0.1).behaviour == BEHAVIOUR_STRAIGHT
    assert controller.counters.missing_regions == 1
    assert controller.counters.rejected_estimates == 1
    controller.observe_estimates(
        0.2, {'front': RegionEstimate(distance=-math.inf, distance_filtered=-math.inf)}
    )
    assert controller.counters.rejected_estimates == 2


def test_infinite_estimate_means_far():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=math.inf, left=math.inf))
    assert controller.update(0.1).behaviour == BEHAVIOUR_STRAIGHT
    assert controller.status().vision_informed


def test_estimate_source_selects_filtered_or_raw():
    raw = vision_controller(estimate_source='raw')
    filtered = vision_controller(estimate_source='filtered')
    for controller in (raw, filtered):
        controller.observe_estimates(0.0, estimates(front=2.0, left=3.0, raw_front=0.9))
    assert raw.update(0.1).behaviour == BEHAVIOUR_VISION_TURN
    assert filtered.update(0.1).behaviour == BEHAVIOUR_STRAIGHT


def test_region_names_are_configurable():
    controller = vision_controller(front_region='ahead', left_region='port')
    controller.observe_estimates(
        0.0, {'ahead': RegionEstimate(distance=0.5, distance_filtered=0.5)}
    )
    assert controller.update(0.1).behaviour == BEHAVIOUR_VISION_TURN


def test_threshold_hysteresis_keeps_turning_until_clear_by_the_margin():
    controller = vision_controller(threshold_hysteresis=0.2, vision_turn_extra_deg=0.0)
    controller.observe_estimates(0.0, estimates(front=1.1, left=3.0))
    assert controller.update(0.1).behaviour == BEHAVIOUR_VISION_TURN
    controller.observe_estimates(0.2, estimates(front=1.3, left=3.0))  # < 1.2 + 0.2
    assert controller.update(0.3).behaviour == BEHAVIOUR_VISION_TURN
    controller.observe_estimates(0.4, estimates(front=1.5, left=3.0))
    assert controller.update(0.5).behaviour == BEHAVIOUR_STRAIGHT
    controller.observe_estimates(0.6, estimates(front=1.3, left=3.0))  # not turning: plain
    assert controller.update(0.7).behaviour == BEHAVIOUR_STRAIGHT


# -- switching and staleness -----------------------------------------------------------------


def test_vision_start_time_elapsed_switches_after_that_long():
    controller = AvoidanceController(AvoidanceConfig(vision_start_time=300.0))
    controller.update(1000.0)  # the first update anchors elapsed time
    controller.observe_estimates(1299.0, estimates(front=0.5))
    assert controller.update(1299.5).behaviour == BEHAVIOUR_STRAIGHT
    assert controller.status().mode == MODE_PROXIMITY_ONLY
    controller.observe_estimates(1300.0, estimates(front=0.5))
    assert controller.update(1300.1).behaviour == BEHAVIOUR_VISION_TURN


def test_vision_start_time_clock_compares_the_clock_itself():
    controller = AvoidanceController(
        AvoidanceConfig(vision_start_time=300.0, vision_start_reference='clock')
    )
    controller.observe_estimates(299.0, estimates(front=0.5))
    assert controller.update(299.5).behaviour == BEHAVIOUR_STRAIGHT
    controller.observe_estimates(300.0, estimates(front=0.5))
    assert controller.update(300.1).behaviour == BEHAVIOUR_VISION_TURN


def test_vision_never_with_minus_one():
    controller = AvoidanceController(AvoidanceConfig(vision_start_time=-1.0))
    controller.update(0.0)
    controller.observe_estimates(1e6, estimates(front=0.1, left=0.1))
    assert controller.update(1e6).behaviour == BEHAVIOUR_STRAIGHT


def test_stale_estimates_fly_proximity_only_at_reduced_speed_and_flag_it():
    controller = vision_controller(estimate_timeout=1.0, stale_speed=0.25)
    controller.observe_estimates(0.0, estimates(front=0.5))
    assert controller.update(0.9).behaviour == BEHAVIOUR_VISION_TURN
    command = controller.update(1.2)
    assert (command.linear_x, command.angular_z) == (0.25, 0.0)
    assert controller.status().estimates_stale
    controller.observe_near_collision(1.3)
    assert controller.update(1.4).behaviour == BEHAVIOUR_EVASIVE_TURN
    controller.observe_estimates(20.0, estimates(front=3.0, left=3.0))
    assert controller.update(20.1).linear_x == 0.55
    assert not controller.status().estimates_stale


def test_no_estimate_at_all_counts_as_stale_once_vision_is_on():
    controller = vision_controller()
    command = controller.update(0.0)
    assert command.linear_x == controller.config.stale_speed
    assert controller.status().estimates_stale
    assert controller.counters.stale_updates == 1


def test_staleness_is_not_reported_in_proximity_only_mode():
    controller = AvoidanceController()
    assert controller.update(0.0).linear_x == 0.55
    assert not controller.status().estimates_stale


def test_time_going_back_is_counted_and_does_not_restart_a_turn():
    config = AvoidanceConfig(evasive_angle_min=90.0, evasive_angle_max=90.0)
    controller = AvoidanceController(config)
    controller.observe_near_collision(100.0)
    duration = math.radians(90.0) / config.evasive_turn_rate
    controller.update(100.0 + duration / 2)
    assert controller.update(5.0).behaviour == BEHAVIOUR_EVASIVE_TURN  # jump back: dt = 0
    assert controller.counters.time_jumps_back == 1
    assert controller.update(5.0 + duration / 2 + 0.01).behaviour == BEHAVIOUR_STRAIGHT


def test_non_finite_time_is_refused():
    with pytest.raises(ValueError, match='finite'):
        AvoidanceController().update(math.nan)


def test_reconfigure_keeps_state_and_validates():
    controller = vision_controller()
    controller.observe_estimates(0.0, estimates(front=1.3, left=3.0))
    assert controller.update(0.1).behaviour == BEHAVIOUR_STRAIGHT
    controller.update_config(front_threshold=1.4)
    assert controller.update(0.2).behaviour == BEHAVIOUR_VISION_TURN
    with pytest.raises(AvoidanceConfigError):
        controller.update_config(front_threshold=-1.0)
    assert controller.config.front_threshold == 1.4


def test_the_learner_and_the_controller_share_one_region_estimate():
    """What the learner produces is what the controller reads (one class, keyword-only)."""
    from delfly_ssl_learner.core import online
    from delfly_ssl_learner.core.estimates import RegionEstimate as Shared

    assert online.RegionEstimate is Shared and RegionEstimate is Shared
    with pytest.raises(TypeError):
        Shared('front', 1.0, 1.0, 0.1)  # a region name never lands in a distance
    estimate = Shared(region='front', distance=1.5, distance_filtered=1.4, spread=0.1)
    controller = vision_controller()
    controller.observe_estimates(0.0, {'front': estimate, 'left': estimate})
    assert controller.counters.estimate_messages == 1
    assert controller.counters.missing_regions == 0
    assert controller.counters.rejected_estimates == 0


# --- late estimates ------------------------------------------------------------------------


def test_a_late_estimate_is_as_near_as_the_distance_flown_since_its_image():
    """Front 1.4 m with the paper's 1.2 m threshold: straight when fresh; 0.4 s old at
    0.55 m/s the vehicle is 0.22 m nearer, below the threshold: it turns."""
    for age, behaviour in ((0.0, BEHAVIOUR_STRAIGHT), (0.4, BEHAVIOUR_VISION_TURN)):
        controller = vision_controller()
        controller.observe_estimates(10.0, estimates(front=1.4, left=3.0), stamp=10.0 - age)
        assert controller.update(10.0).behaviour == behaviour, age
    off = vision_controller(lag_compensation=False)
    off.observe_estimates(10.0, estimates(front=1.4, left=3.0), stamp=9.6)
    assert off.update(10.0).behaviour == BEHAVIOUR_STRAIGHT
    # Without a stamp the age runs from the arrival: 0.4 s later it is as old.
    unstamped = vision_controller()
    unstamped.observe_estimates(10.0, estimates(front=1.4, left=3.0))
    assert unstamped.update(10.0).behaviour == BEHAVIOUR_STRAIGHT
    assert unstamped.update(10.4).behaviour == BEHAVIOUR_VISION_TURN


def test_an_estimate_of_an_old_image_is_stale_and_its_age_is_counted():
    controller = vision_controller(estimate_timeout=1.0, stale_speed=0.25)
    controller.observe_estimates(10.0, estimates(front=3.0, left=3.0), stamp=8.5)
    command = controller.update(10.0)  # it arrived now, but shows the room of 1.5 s ago
    assert (command.linear_x, command.angular_z) == (0.25, 0.0)
    assert controller.status().estimates_stale
    controller.observe_estimates(10.1, estimates(front=3.0, left=3.0), stamp=10.05)
    assert controller.update(10.1).linear_x == 0.55
    age = controller.status().estimate_age
    assert age.count == 2 and age.largest == pytest.approx(1.5)
    assert age.last == pytest.approx(0.05) and age.mean == pytest.approx(0.775)


def test_a_stamp_of_another_clock_is_counted_and_the_arrival_used():
    """A wall-clock stamp against sim time (or the reverse): no age from it."""
    controller = vision_controller()
    for stamp in (1.7e9, 5.0, 30.0):  # far ahead, far behind, ahead by more than the skew
        controller.observe_estimates(20.0, estimates(front=3.0, left=3.0), stamp=stamp)
        assert controller.update(20.0).behaviour == BEHAVIOUR_STRAIGHT
    assert controller.counters.stamp_clock_mismatches == 3
    assert controller.status().estimate_age.count == 0
    # A stamp a little ahead (the two nodes' readings of /clock): age 0, not a mismatch.
    controller.observe_estimates(20.0, estimates(front=3.0, left=3.0), stamp=20.1)
    assert controller.counters.stamp_clock_mismatches == 3
    assert controller.status().estimate_age.last == 0.0


def test_lag_compensation_must_be_a_boolean():
    with pytest.raises(AvoidanceConfigError, match='lag_compensation'):
        AvoidanceConfig(lag_compensation=1).validate()  # type: ignore[arg-type]


# --- which way to turn -----------------------------------------------------------------------


def test_away_turns_right_on_an_oblique_approach_to_an_obstacle_on_the_left():
    """Left 1.0 m, front 1.6 m: the obstacle is on the left; `away` turns right and keeps
    that side until the turn ends, `left` (the paper) turns left."""
    away = vision_controller(vision_turn_direction='away', vision_turn_extra_deg=0.0)
    away.observe_estimates(1.0, estimates(front=1.6, left=1.0))
    command = away.update(1.0)
    assert command.behaviour == BEHAVIOUR_VISION_TURN and command.angular_z == -1.5
    # Mid-turn the front comes nearer than the left: the turn keeps its side.
    away.observe_estimates(1.1, estimates(front=0.9, left=1.2))
    assert away.update(1.1).angular_z == -1.5
    away.observe_estimates(1.2, estimates(front=3.0, left=3.0))  # clear: straight
    assert away.update(1.2).behaviour == BEHAVIOUR_STRAIGHT
    away.observe_estimates(1.3, estimates(front=0.9, left=1.2))  # head-on: a new turn, left
    assert away.update(1.3).angular_z == 1.5
    assert away.counters.vision_turns_right == 1
    paper = vision_controller(vision_turn_extra_deg=0.0)
    paper.observe_estimates(1.0, estimates(front=1.6, left=1.0))
    assert paper.update(1.0).angular_z == 1.5


def test_away_turns_left_when_the_left_is_not_clearly_nearer_or_unknown():
    for front, left in ((1.0, 0.8), (1.0, NAN), (NAN, 1.0)):
        controller = vision_controller(vision_turn_direction='away', turn_away_margin=0.3)
        controller.observe_estimates(1.0, estimates(front=front, left=left))
        assert controller.update(1.0).angular_z == 1.5, (front, left)


def test_the_turn_direction_and_margin_are_validated():
    with pytest.raises(AvoidanceConfigError, match='vision_turn_direction'):
        AvoidanceConfig(vision_turn_direction='right').validate()
    with pytest.raises(AvoidanceConfigError, match='turn_away_margin'):
        AvoidanceConfig(turn_away_margin=-0.1).validate()
