"""Pure core tests: framing under garbage, signing, supervision, shaping, mapping, images."""

import math
import os
import random

import numpy as np
import pytest
from delfly_hw_bridge.mavlink.command import (
    CommandLimits,
    CommandShaper,
    Setpoint,
    from_attitude_target,
    from_manual_control,
    to_attitude_target,
    to_manual_control,
)
from delfly_hw_bridge.mavlink.dialect import mavlink2, new_codec
from delfly_hw_bridge.mavlink.framing import FrameEncoder, FrameParser
from delfly_hw_bridge.mavlink.image_transfer import (
    JPEG,
    PNG,
    RAW8U,
    ImageDecodeError,
    ImageReassembler,
    decode_image,
    encode_image,
)
from delfly_hw_bridge.mavlink.mapping import (
    HistogramAssembler,
    MappingError,
    OdometryAssembler,
    distance_sensor_to_range,
    encode_histogram,
)
from delfly_hw_bridge.mavlink.signing import (
    SignatureVerifier,
    SigningKeyError,
    load_signing_key,
    signature_of,
)
from delfly_hw_bridge.mavlink.supervision import HeartbeatSupervisor, LinkState
from delfly_hw_bridge.mavlink.transport import LinkUrlError, parse_link_url

pytestmark = pytest.mark.unit

KEY = bytes(range(32))


def heartbeat(encoder: FrameEncoder) -> bytes:
    return encoder.pack(encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))


def corrupt_crc(frame: bytes) -> bytes:
    data = bytearray(frame)
    data[-1] ^= 0x5A
    return bytes(data)


def garbled_stream(valid: int, *, with_bad_crc: bool) -> bytearray:
    """`valid` ATTITUDE frames (time_boot_ms 0, 1, ...), each followed by 20 bytes of garbage
    biased towards start markers and, with_bad_crc, a CRC-corrupted copy of the frame."""
    rng = random.Random(7)
    encoder = FrameEncoder(1, 1)
    stream = bytearray()
    for i in range(valid):
        msg = encoder.codec.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        stream += encoder.pack(msg)
        stream += bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(20))
        if with_bad_crc:
            stream += corrupt_crc(encoder.pack(msg))
    return stream


def test_valid_frames_survive_garbage_and_crc_errors():
    valid = 400
    stream = garbled_stream(valid, with_bad_crc=True)
    stream += bytes(300)  # the line keeps going; a garbage 'frame' at the end waits for it
    parser = FrameParser()
    frames = []
    for start in range(0, len(stream), 61):
        frames += parser.feed(bytes(stream[start : start + 61]))
    got = [f.message.time_boot_ms for f in frames]
    survival = len(got) / valid
    print(f'\nMEASURED framer survival {len(got)}/{valid} = {survival:.4f}', parser.counters)
    assert got == list(range(valid))
    assert parser.counters.bad_crc >= valid
    assert parser.counters.garbage_bytes > valid * 20


def test_pymavlink_parser_baseline_loses_frames_under_the_same_garbage():
    # Context for the measured figure: pymavlink's own parser on the same kind of stream.
    valid = 200
    stream = garbled_stream(valid, with_bad_crc=False)
    codec = new_codec(0, 0)
    ok = 0
    for start in range(0, len(stream), 61):
        for message in codec.parse_buffer(bytes(stream[start : start + 61])) or []:
            ok += message.get_type() == 'ATTITUDE'
    stream += bytes(300)
    parser = FrameParser()
    ours = len(parser.feed(bytes(stream)))
    print(f'\nMEASURED pymavlink parse_buffer survival {ok}/{valid}; framer {ours}/{valid}')
    assert ours == valid
    assert ok <= ours


def test_sequence_gaps_count_dropped_messages():
    encoder = FrameEncoder(1, 1)
    frames = [heartbeat(encoder) for _ in range(10)]
    parser = FrameParser()
    for index, frame in enumerate(frames):
        if index not in (3, 4, 7):
            parser.feed(frame)
    assert parser.counters.dropped_messages == 3


def test_unknown_message_id_is_counted():
    encoder = FrameEncoder(1, 1)
    unknown = bytearray(heartbeat(encoder))
    unknown[7:10] = (0xFF, 0xFF, 0x0F)  # message id not in the dialect
    parser = FrameParser()
    frames = parser.feed(bytes(unknown) + heartbeat(encoder))
    assert len(frames) == 1 and parser.counters.unknown_messages == 1
    # Not followed by a verifiable frame: its marker is treated as garbage instead.
    parser.feed(bytes(unknown) + b'junk')
    assert parser.counters.unknown_messages == 1


def unknown_frame(encoder: FrameEncoder, msg_id: int = 0x0FFFFF) -> bytes:
    """A well-formed v2 frame of a message id the dialect does not know."""
    frame = bytearray(heartbeat(encoder))
    frame[7:10] = msg_id.to_bytes(3, 'little')
    return bytes(frame)


def test_unknown_frames_back_to_back_are_each_counted_once():
    encoder = FrameEncoder(1, 1)
    for run in (2, 3, 7):
        parser = FrameParser()
        frames = parser.feed(unknown_frame(encoder) * run + heartbeat(encoder))
        assert len(frames) == 1
        # Before: the first of two was counted as 21 garbage bytes, and the second as unknown.
        assert parser.counters.unknown_messages == run
        assert parser.counters.garbage_bytes == 0
    # A run that ends in junk is not verifiable: all of it is garbage, none of it unknown.
    parser = FrameParser()
    run = unknown_frame(encoder) * 2
    parser.feed(heartbeat(encoder) + run + b'junk')
    parser.end_of_stream()
    assert parser.counters.unknown_messages == 0
    assert parser.counters.garbage_bytes == len(run) + 4


def test_unknown_frame_at_the_end_of_a_stream_is_counted_when_it_ends():
    encoder = FrameEncoder(1, 1)
    parser = FrameParser()
    assert len(parser.feed(heartbeat(encoder) + unknown_frame(encoder))) == 1
    assert parser.counters.unknown_messages == 0  # a stream: the next bytes may disprove it
    assert parser.end_of_stream() == []
    assert parser.counters.unknown_messages == 1 and parser.counters.garbage_bytes == 0
    # A partial frame at the end is garbage, and the next stream starts afresh.
    partial = heartbeat(encoder)[:9]
    parser.feed(partial)
    parser.end_of_stream()
    assert parser.counters.garbage_bytes == len(partial)
    assert len(parser.feed(heartbeat(encoder))) == 1
    # A datagram's end needed no such call (unchanged).
    datagram = FrameParser(datagrams=True)
    datagram.feed(heartbeat(encoder) + unknown_frame(encoder))
    assert datagram.counters.unknown_messages == 1


def test_every_byte_of_a_mixed_stream_lands_in_exactly_one_counter():
    """Known, unknown and junk bytes (no start markers) in random order, fed in random
    pieces: the counters equal what was put in, exactly."""
    rng = random.Random(3)
    encoder = FrameEncoder(1, 1)
    stream = bytearray()
    known = unknown = junk = 0
    previous = 'known'
    for _ in range(600):
        kind = rng.choice(('known', 'unknown', 'unknown', 'junk'))
        if kind == 'junk' and previous == 'unknown':
            kind = 'known'  # junk right after an unknown frame would disprove it
        if kind == 'known':
            stream += heartbeat(encoder)
            known += 1
        elif kind == 'unknown':
            stream += unknown_frame(encoder, rng.randrange(0x10000, 0x1000000))
            unknown += 1
        else:
            size = rng.randrange(1, 40)
            stream += bytes(
                rng.choice([b for b in range(256) if b not in (0xFD, 0xFE)]) for _ in range(size)
            )
            junk += size
        previous = kind
    parser = FrameParser()
    frames = []
    start = 0
    while start < len(stream):
        size = rng.randrange(1, 120)
        frames += parser.feed(bytes(stream[start : start + size]))
        start += size
    frames += parser.end_of_stream()
    counters = parser.counters
    assert (len(frames), counters.frames_ok) == (known, known)
    assert counters.unknown_messages == unknown
    assert counters.garbage_bytes == junk
    assert counters.bad_crc == counters.bad_header == 0


def test_signing_accepts_signed_refuses_unsigned_forged_and_replayed():
    signed = FrameEncoder(1, 1, key=KEY, timestamp=10**12)
    plain = FrameEncoder(1, 1)
    forger = FrameEncoder(1, 1, key=bytes(32), timestamp=10**12 + 50)
    parser = FrameParser(SignatureVerifier(KEY, local_timestamp=10**12))
    good = heartbeat(signed)
    assert len(parser.feed(good)) == 1
    assert parser.feed(heartbeat(plain)) == []
    assert parser.feed(heartbeat(forger)) == []
    assert parser.feed(good) == []  # replay of the same timestamp
    assert len(parser.feed(heartbeat(signed))) == 1  # the genuine stream still works
    c = parser.counters
    assert (c.unsigned_refused, c.bad_signature_refused, c.replay_refused) == (1, 1, 1)
    assert c.frames_ok == 2


def test_forged_frame_with_future_timestamp_does_not_block_the_stream():
    parser = FrameParser(SignatureVerifier(KEY, local_timestamp=10**12))
    genuine = FrameEncoder(1, 1, key=KEY, timestamp=10**12)
    frame = bytearray(heartbeat(FrameEncoder(1, 1, key=KEY, timestamp=10**12)))
    frame[-12:-6] = (10**13).to_bytes(6, 'little')  # timestamp changed, signature now wrong
    assert parser.feed(bytes(frame)) == []
    assert len(parser.feed(heartbeat(genuine))) == 1
    assert signature_of(KEY, bytes(frame[:-6])) != bytes(frame[-6:])


def test_signing_key_file_formats(tmp_path):
    raw = tmp_path / 'raw.key'
    raw.write_bytes(KEY)
    hexed = tmp_path / 'hex.key'
    hexed.write_text(KEY.hex() + '\n')
    bad = tmp_path / 'bad.key'
    bad.write_text('secret')
    assert load_signing_key(str(raw)) == KEY == load_signing_key(str(hexed))
    with pytest.raises(SigningKeyError):
        load_signing_key(str(bad))
    with pytest.raises(SigningKeyError):
        load_signing_key(str(tmp_path / 'missing.key'))


def test_supervisor_detects_loss_after_timeout_and_recovers():
    sup = HeartbeatSupervisor(2.0)
    assert sup.poll(0.0) is None and sup.state is LinkState.WAITING
    assert sup.heartbeat(0.0).state is LinkState.CONNECTED
    sup.heartbeat(1.0)
    assert sup.poll(2.9) is None
    lost = sup.poll(3.0)
    assert lost.state is LinkState.LOST and lost.since_heartbeat == pytest.approx(2.0)
    assert sup.poll(3.5) is None  # reported once
    assert sup.heartbeat(4.0).state is LinkState.CONNECTED and sup.recoveries == 1


def test_shaper_clamps_slews_and_stops_safely():
    limits = CommandLimits(
        max_linear_x=1.0,
        max_angular_z=1.0,
        max_linear_accel=1.0,
        max_angular_accel=10.0,
        cmd_timeout=0.5,
        stop_repeats=2,
    )
    shaper = CommandShaper(limits)
    assert shaper.tick(0.0) is None  # nothing commanded yet: silence
    assert shaper.set_target(5.0, -9.0, 0.0)
    sp = shaper.tick(0.1)
    assert sp.linear_x == pytest.approx(0.1) and sp.angular_z == pytest.approx(-1.0)
    assert not shaper.set_target(math.nan, 0.0, 0.1) and shaper.rejected == 1
    shaper.set_target(1.0, 0.0, 0.4)
    sp = shaper.tick(0.5)
    assert sp.linear_x == pytest.approx(0.5)  # 0.1 + 1 m/s^2 * 0.4 s
    # cmd_vel stale after 0.5 s: two neutral setpoints, then silence.
    assert shaper.tick(1.0) == Setpoint(0.0, 0.0, neutral=True)
    assert shaper.tick(1.05) == Setpoint(0.0, 0.0, neutral=True)
    assert shaper.tick(1.1) is None


def test_shaper_requires_fresh_command_after_link_loss():
    shaper = CommandShaper(CommandLimits())
    shaper.set_target(0.5, 0.0, 0.0)
    shaper.link_lost(0.1)
    # Issue 10: a loss while commanding is a safe stop, like stale cmd_vel: the neutral
    # setpoints first (stop_repeats of them, sent even though the link is down), then silence.
    neutral = [shaper.tick(0.15 + 0.01 * i, link_up=False) for i in range(5)]
    assert neutral == [Setpoint(0.0, 0.0, neutral=True)] * 5 and shaper.stops == 1
    assert shaper.tick(0.2) is None
    shaper.set_target(0.5, 0.0, 0.3)
    assert shaper.tick(0.35) is not None


def test_shaper_link_down_flies_nothing_but_the_safe_stop():
    shaper = CommandShaper(CommandLimits(stop_repeats=3))
    # No link yet: a fresh cmd_vel is kept but not flown, and no neutral setpoints either.
    shaper.set_target(0.8, 0.5, 0.0)
    assert shaper.tick(0.05, link_up=False) is None
    assert shaper.tick(0.1).linear_x > 0.0  # the first heartbeat came: it flies
    # Loss while commanding: neutral setpoints at once, even with cmd_vel still fresh.
    shaper.link_lost(0.15)
    shaper.set_target(0.8, 0.5, 0.16)  # the controller keeps publishing into the outage
    out = [shaper.tick(0.2 + 0.05 * i, link_up=False) for i in range(5)]
    assert out == [Setpoint(0.0, 0.0, neutral=True)] * 3 + [None, None]
    # Back: a cmd_vel newer than the loss resumes, slewing up from zero.
    resumed = shaper.tick(0.5)
    assert resumed is not None and not resumed.neutral and resumed.linear_x < 0.8
    # Loss while already silent (stale cmd_vel, stop done): nothing new is sent.
    idle = CommandShaper(CommandLimits(stop_repeats=1))
    idle.set_target(0.5, 0.0, 0.0)
    assert idle.tick(0.6).neutral and idle.tick(0.65) is None
    idle.link_lost(0.7)
    assert idle.tick(0.75, link_up=False) is None and idle.stops == 1


def test_command_encodings_round_trip():
    limits = CommandLimits(max_linear_x=1.0, max_angular_z=1.5, hover_thrust=0.4)
    sp = Setpoint(0.55, 0.75)
    x, y, z, r = to_manual_control(sp, limits)
    assert (x, y, z, r) == (550, 0, 400, -500)  # yaw stick right-positive
    back = from_manual_control(x, r, limits)
    assert back.linear_x == pytest.approx(0.55) and back.angular_z == pytest.approx(0.75)
    q, yaw_rate, thrust = to_attitude_target(sp, limits)
    assert yaw_rate == pytest.approx(-0.75) and thrust == pytest.approx(0.4)
    back = from_attitude_target(list(q), yaw_rate, limits)
    assert back.linear_x == pytest.approx(0.55) and back.angular_z == pytest.approx(0.75)


def distance_message(current: int, orientation: int = 0):
    return new_codec(1, 1).distance_sensor_encode(
        1000, 2, 60, current, mavlink2.MAV_DISTANCE_SENSOR_INFRARED, 0, orientation, 0
    )


def test_distance_sensor_centimetres_to_rep117_range():
    sample = distance_message(45)
    r = distance_sensor_to_range(sample, 0.17)
    assert (r.range, r.min_range, r.max_range) == (0.45, 0.02, 0.6)
    assert r.radiation_type == 1 and r.field_of_view == 0.17
    assert distance_sensor_to_range(distance_message(60), 0.17).range == math.inf
    assert distance_sensor_to_range(distance_message(1), 0.17).range == -math.inf
    with pytest.raises(MappingError):
        distance_sensor_to_range(distance_message(45, orientation=25), 0.17)  # downward


def test_ned_attitude_and_position_become_enu_odometry():
    codec = new_codec(1, 1)
    odom = OdometryAssembler()
    # Heading north-east in NED (yaw 45°), flying 1 m/s along it, 2 m up, yawing right.
    yaw = math.pi / 4
    odom.attitude(codec.attitude_encode(0, 0.0, 0.0, yaw, 0.0, 0.0, 0.2))
    v = (math.cos(yaw), math.sin(yaw))
    sample = odom.local_position(codec.local_position_ned_encode(0, 3.0, 1.0, -2.0, *v, 0.0))
    assert sample.position == (1.0, 3.0, 2.0)
    assert sample.linear[0] == pytest.approx(1.0) and sample.linear[1] == pytest.approx(0.0)
    assert sample.angular[2] == pytest.approx(-0.2)  # right turn is negative in FLU
    x, y, z, w = sample.orientation
    yaw_enu = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert yaw_enu == pytest.approx(math.pi / 4)  # NE is 45° from east too


def test_histograms_group_by_frame_and_reject_bad_payloads():
    codec = new_codec(1, 100)
    assembler = HistogramAssembler(['front', 'left'])

    def msg(region, frame, bins, patches=35):
        name, data = encode_histogram(region, patches, bins)
        return codec.debug_float_array_encode(123, name, frame, data)

    bins = [1 / 24] * 24
    assert assembler.add(msg('front', 1, bins)) == []
    (done,) = assembler.add(msg('left', 1, bins))
    assert done.complete and {r.region for r in done.regions} == {'front', 'left'}
    assert done.regions[0].num_patches == 35 and len(done.regions[0].bins) == 24
    assembler.add(msg('front', 2, bins))
    (partial,) = assembler.add(msg('front', 3, bins))
    assert not partial.complete and assembler.incomplete == 1
    name, data = encode_histogram('front', 35, bins)
    data[1] = 99.0
    with pytest.raises(MappingError):
        assembler.add(codec.debug_float_array_encode(0, name, 4, data))
    with pytest.raises(MappingError):
        encode_histogram('front', 35, [0.0] * 57)


def image_messages(transfer):
    codec = new_codec(1, 100)
    hs = transfer.handshake_message(codec)
    chunks = [codec.encapsulated_data_encode(i, c) for i, c in enumerate(transfer.chunks)]
    return hs, chunks


def pack_unpack(message):
    """Through the wire format, so zero-truncated payloads are exercised too."""
    encoder = FrameEncoder(1, 100)
    return FrameParser().feed(encoder.pack(message))[0].message


def test_raw_image_full_frame_in_order_and_with_a_lost_packet():
    rng = np.random.default_rng(1)
    pixels = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    pixels[-1, -40:] = 0  # trailing zeros, truncated on the wire by MAVLink 2
    transfer = encode_image(pixels, RAW8U)
    hs, chunks = image_messages(transfer)
    assembler = ImageReassembler()
    assembler.handshake(pack_unpack(hs), 0.0)
    results = [assembler.chunk(pack_unpack(c), 0.01) for c in chunks]
    assert all(r is None for r in results[:-1])
    image = results[-1]
    assert image.encoding == 'rgb8' and np.array_equal(image.pixels, pixels)
    # Same image with packet 5 lost: nothing published, counted when the next one starts.
    assembler.handshake(hs, 1.0)
    for index, chunk in enumerate(chunks):
        if index != 5:
            assert assembler.chunk(chunk, 1.01) is None
    assembler.handshake(hs, 2.0)
    assert assembler.counters.incomplete == 1 and assembler.counters.completed == 1


def test_jpeg_image_out_of_order_and_lost_handshake():
    pixels = np.zeros((96, 128, 3), np.uint8)
    pixels[:, :64] = (200, 30, 30)
    transfer = encode_image(pixels, JPEG, 90)
    hs, chunks = image_messages(transfer)
    assembler = ImageReassembler()
    assembler.handshake(hs, 0.0)
    image = None
    for chunk in reversed(chunks):
        image = assembler.chunk(chunk, 0.0) or image
    assert image is not None and image.encoding == 'rgb8'
    assert abs(int(image.pixels[10, 10, 0]) - 200) < 10  # red stays red: RGB order kept
    # No handshake: chunks are orphans, never an image.
    assert all(assembler.chunk(c, 1.0) is None for c in chunks)
    assert assembler.counters.orphan_packets == len(chunks)


def test_png_of_16_bit_samples_is_refused_not_published_as_mono8():
    import cv2

    pixels = np.arange(96 * 128, dtype=np.uint16).reshape(96, 128)
    ok, encoded = cv2.imencode('.png', pixels)
    assert ok
    with pytest.raises(ImageDecodeError, match='uint16'):
        decode_image(PNG, encoded.tobytes(), 128, 96, 1)
    # An 8-bit grey PNG still decodes to mono8, unchanged.
    grey = (pixels % 256).astype(np.uint8)
    image = decode_image(PNG, cv2.imencode('.png', grey)[1].tobytes(), 128, 96, 2)
    assert image.encoding == 'mono8' and np.array_equal(image.pixels, grey)


def test_link_urls():
    assert parse_link_url('udpin:0.0.0.0:14550').local_port == 14550
    url = parse_link_url('udpout:127.0.0.1:14555')
    assert (url.remote_host, url.remote_port) == ('127.0.0.1', 14555)
    assert parse_link_url('serial:/dev/ttyUSB0:921600').baud == 921600
    assert parse_link_url('tcp:10.0.0.1:5760').remote_port == 5760
    for bad in ('udpin:x', 'serial:/dev/ttyUSB0:12345', 'tcp:h:99999', 'carrier-pigeon:1'):
        with pytest.raises(LinkUrlError):
            parse_link_url(bad)


def test_serial_transport_over_a_pty():
    from delfly_hw_bridge.mavlink.transport import SerialTransport

    master, slave = os.openpty()
    try:
        transport = SerialTransport(parse_link_url(f'serial:{os.ttyname(slave)}:57600'))
        transport.open()
        encoder = FrameEncoder(1, 1)
        os.write(master, heartbeat(encoder))
        data = b''
        for _ in range(20):
            data += transport.read(0.05)
            if len(data) >= 21:
                break
        assert FrameParser().feed(data)[0].message.get_type() == 'HEARTBEAT'
        transport.write(b'\xfd\x00')
        assert os.read(master, 2) == b'\xfd\x00'
        transport.close()
    finally:
        os.close(master)
        os.close(slave)


def test_a_flood_of_frames_the_handler_rejects_is_counted_and_logged_once_a_period(caplog):
    import logging

    from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink

    def reject(frame: object) -> None:
        raise ValueError('bad attitude')

    link = MavlinkLink(LinkConfig('udpin:127.0.0.1:0', target_system=1), reject)
    encoder = FrameEncoder(1, 1)
    message = encoder.codec.attitude_encode(0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    frames = FrameParser().feed(encoder.pack(message) * 500)
    assert len(frames) == 500
    with caplog.at_level(logging.WARNING, logger='delfly_hw_bridge.link'):
        for frame in frames:
            link._dispatch(frame)
    assert link.stats().handler_errors == 500
    lines = [r for r in caplog.records if 'frame handler rejected' in r.getMessage()]
    assert len(lines) == 1 and 'bad attitude' in lines[0].getMessage()


def test_every_error_of_the_package_derives_from_its_one_base(tmp_path):
    """One `except HwBridgeError` catches what the bridge raises on purpose; the value errors
    stay ValueErrors for callers that expect the built-in kind."""
    from delfly_hw_bridge.errors import BridgeConfigError, HwBridgeError
    from delfly_hw_bridge.mavlink.image_transfer import ImageDecodeError
    from delfly_hw_bridge.mavlink.mapping import MappingError
    from delfly_hw_bridge.mavlink.signing import SigningKeyError
    from delfly_hw_bridge.mavlink.transport import TransportError

    for error in (BridgeConfigError, ImageDecodeError, MappingError, SigningKeyError):
        assert issubclass(error, HwBridgeError), error
    assert issubclass(TransportError, HwBridgeError)
    for error in (ImageDecodeError, MappingError, LinkUrlError):
        assert issubclass(error, HwBridgeError) and issubclass(error, ValueError), error
    with pytest.raises(HwBridgeError):
        parse_link_url('carrier-pigeon:1')
    with pytest.raises(HwBridgeError) as raised:
        load_signing_key(str(tmp_path / 'missing.key'))
    assert raised.value.__cause__ is not None  # the OSError it comes from is kept


def test_the_expected_dictionary_refuses_what_a_learner_could_not_use(tmp_path):
    """messages.ExpectedDictionary: the rule the bridge applies to on-board histograms."""
    from delfly_hw_bridge.errors import BridgeConfigError
    from delfly_hw_bridge.mavlink.mapping import HistogramSample, RegionHistogram
    from delfly_hw_bridge.messages import ExpectedDictionary
    from delfly_ssl_learner.core.textons import TextonDictionary, save_dictionary

    def sample(sent: str, bins: int = 4) -> HistogramSample:
        regions = (RegionHistogram('front', 70, (1.0 / bins,) * bins, sent),)
        return HistogramSample(1, 0, regions, True, sent)

    board, other = '0123456789abcdef', 'fedcba9876543210'
    expected = ExpectedDictionary(board)
    assert expected.refusal(sample(board)) is None and expected.published_id(sample('')) == board
    assert expected.refusal(sample(other))[0] == 'dictionary_mismatch'
    assert ExpectedDictionary().refusal(sample(''))[0] == 'dictionary_unknown'
    assert ExpectedDictionary().published_id(sample(other)) == other
    dictionary = TextonDictionary(np.random.default_rng(1).uniform(0, 255, (4, 5, 5, 3)))
    save_dictionary(dictionary, tmp_path / 'board.json')
    from_file = ExpectedDictionary.configured('', str(tmp_path / 'board.json'))
    assert from_file == ExpectedDictionary(dictionary.dictionary_id, 4)
    key, reason = from_file.refusal(sample(dictionary.dictionary_id, bins=5))
    assert key == 'histogram_length' and '(4)' in reason
    with pytest.raises(BridgeConfigError, match='contradicts'):
        ExpectedDictionary.configured(board, str(tmp_path / 'board.json'))
