"""Core: dictionary fingerprints in histograms, odom fallbacks, vehicle-to-host time mapping."""

import math

import pytest
from delfly_hw_bridge.mavlink.dialect import new_codec
from delfly_hw_bridge.mavlink.mapping import (
    MAX_HISTOGRAM_BINS,
    BootTimeMapper,
    HistogramAssembler,
    MappingError,
    OdometryAssembler,
    decode_histogram,
    encode_histogram,
    fingerprint_to_words,
    words_to_fingerprint,
)

pytestmark = pytest.mark.unit

CODEC = new_codec(1, 100)
BINS = [1 / 24] * 24


def histogram_message(region, frame, dictionary_id='', bins=BINS):
    name, data = encode_histogram(region, 35, bins, dictionary_id)
    return CODEC.debug_float_array_encode(7, name, frame, data)


def test_fingerprint_round_trips_through_float32_words():
    for dictionary_id in ('0123456789abcdef', 'ffffffffffffffff', '0000000000000001'):
        assert words_to_fingerprint(fingerprint_to_words(dictionary_id)) == dictionary_id
    assert words_to_fingerprint(fingerprint_to_words('')) == ''
    for bad in ('xyz', '0123', '0000000000000000'):
        with pytest.raises(MappingError):
            fingerprint_to_words(bad)
    with pytest.raises(MappingError):
        words_to_fingerprint([1.5, 0.0, 0.0, 0.0])


def test_histogram_carries_the_fingerprint_and_must_sum_to_one():
    region = decode_histogram(histogram_message('front', 1, 'a1b2c3d4e5f60718'))
    assert region.dictionary_id == 'a1b2c3d4e5f60718' and len(region.bins) == 24
    assert decode_histogram(histogram_message('front', 1)).dictionary_id == ''
    # The largest histogram still leaves room for the fingerprint.
    widest = [1 / MAX_HISTOGRAM_BINS] * MAX_HISTOGRAM_BINS
    assert decode_histogram(histogram_message('full', 1, 'a1b2c3d4e5f60718', widest))
    with pytest.raises(MappingError, match='sum'):
        decode_histogram(histogram_message('front', 1, bins=[0.5] * 24))


def test_regions_of_one_frame_must_agree_on_the_dictionary():
    assembler = HistogramAssembler(['front', 'left'])
    assembler.add(histogram_message('front', 3, 'a1b2c3d4e5f60718'))
    with pytest.raises(MappingError, match='different dictionary'):
        assembler.add(histogram_message('left', 3, '1111111111111111'))
    (sample,) = assembler.add(histogram_message('left', 3, 'a1b2c3d4e5f60718'))
    assert sample.complete and sample.dictionary_id == 'a1b2c3d4e5f60718'


def test_odom_prefers_local_position_then_vfr_hud_then_attitude():
    odom = OdometryAssembler(fallback_after=1.0)
    attitude = CODEC.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3)  # facing north
    # Only ATTITUDE so far: orientation and rates, unknown speed and position as NaN.
    sample = odom.attitude(attitude, now=0.0)
    assert sample.source == 'attitude' and not sample.linear_known
    assert all(math.isnan(v) for v in sample.linear + sample.position)
    assert sample.angular[2] == pytest.approx(-0.3) and sample.time_boot_ms == 100
    # VFR_HUD arrives: it drives odom; ATTITUDE alone no longer emits.
    hud = CODEC.vfr_hud_encode(0.6, 0.5, 90, 50, 1.0, 0.0)  # 0.5 m/s towards east
    sample = odom.vfr_hud(hud, now=0.1)
    assert sample.source == 'vfr_hud' and sample.linear == (0.5, 0.0, 0.0)
    assert sample.time_boot_ms is None  # VFR_HUD has no time: stamped on arrival
    x, y, z, w = sample.orientation
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(0.0)
    assert odom.attitude(attitude, now=0.15) is None
    sample = odom.vfr_hud(hud, now=0.3)  # 0.2 s at 0.5 m/s east, dead reckoned
    assert sample.position[0] == pytest.approx(0.1) and sample.position[1] == pytest.approx(0.0)
    assert not sample.position_known
    # LOCAL_POSITION_NED wins while it arrives; VFR_HUD is then silent.
    local = CODEC.local_position_ned_encode(200, 1.0, 2.0, -0.5, 0.0, 0.5, 0.0)
    assert odom.local_position(local, now=0.4).source == 'local_position'
    assert odom.vfr_hud(hud, now=0.5) is None
    # Local position stops: after fallback_after the HUD takes over again, then ATTITUDE.
    assert odom.vfr_hud(hud, now=1.5).source == 'vfr_hud'
    assert odom.attitude(attitude, now=3.0).source == 'attitude'
    assert odom.source_counts['local_position'] == 1


def test_odom_fallback_rejects_bad_hud_values():
    odom = OdometryAssembler()
    with pytest.raises(MappingError):
        odom.vfr_hud(CODEC.vfr_hud_encode(0.0, -1.0, 90, 50, 1.0, 0.0), now=0.0)
    with pytest.raises(MappingError):
        odom.vfr_hud(CODEC.vfr_hud_encode(0.0, math.nan, 90, 50, 1.0, 0.0), now=0.0)
    with pytest.raises(ValueError):
        OdometryAssembler(fallback_after=0.0)


def test_boot_time_mapping_removes_jitter_and_follows_a_reboot():
    mapper = BootTimeMapper()
    # The vehicle stamps every 100 ms from boot 10 s; arrival = boot + 50 s + a jittery delay.
    delays = [0.030, 0.005, 0.020, 0.012, 0.040, 0.006]
    stamps = [mapper.to_host(10_000 + 100 * i, 60.0 + 0.1 * i + d) for i, d in enumerate(delays)]
    for stamp, i, d in zip(stamps, range(6), delays, strict=True):
        assert stamp <= 60.0 + 0.1 * i + d + 1e-9  # never after arrival
    # After the least-delayed sample the arrival jitter (up to 35 ms) is gone: the spacing
    # is the vehicle's 100 ms plus at most the allowed clock drift creep (0.1 ms per step).
    spacing = [b - a for a, b in zip(stamps[1:], stamps[2:], strict=False)]
    assert spacing == pytest.approx([0.1] * 4, abs=2e-4)
    # Reboot: time_boot_ms starts over, mapping restarts from the new offset.
    stamp = mapper.to_host(50, 80.0)
    assert mapper.resets == 1 and stamp == pytest.approx(80.0)
