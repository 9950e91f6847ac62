"""DelFly emulator: the vehicle side of the MAVLink link (autopilot + camera board), no rclpy.

A vehicle model (any `VehicleModel`, injected) is stepped in real time; its frames go out as
MAVLink exactly as the DelFly would send them:

- autopilot (component 1): HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and VFR_HUD (or fewer,
  see `odometry`), DISTANCE_SENSOR (cm);
- camera board (component 100): HEARTBEAT, images over DATA_TRANSMISSION_HANDSHAKE +
  ENCAPSULATED_DATA, and texton histograms as DEBUG_FLOAT_ARRAY (with the dictionary's
  fingerprint, see mapping.encode_histogram) when a dictionary is given.

Inbound MANUAL_CONTROL or SET_ATTITUDE_TARGET steer the model; when commands stop for
`command_timeout` seconds the on-board autopilot flies again (the model gets command=None).

The vehicle is not chosen here, so flying a real DelFly needs no simulator: the
`delfly_emulator` process (delfly_bringup.emulator) flies delfly_sim_bridge's simulator
through `argument_parser()` and `run()`.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from typing import Protocol

import numpy as np

from .mavlink.command import (
    CommandLimits,
    Setpoint,
    from_attitude_target,
    from_manual_control,
)
from .mavlink.dialect import COMP_ID_AUTOPILOT, COMP_ID_CAMERA, MAVLink, mavlink2
from .mavlink.framing import Frame
from .mavlink.image_transfer import JPEG, RAW8U, ImageDecodeError, encode_image
from .mavlink.link import LinkConfig, MavlinkLink
from .mavlink.mapping import MappingError, encode_histogram, range_to_centimetres
from .mavlink.signing import load_signing_key

_LOG = logging.getLogger('delfly_hw_bridge.emulator')


class VehicleFrame(Protocol):
    """What a vehicle model step returns (delfly_sim_bridge's SimFrame satisfies it).

    Read-only members: the emulator only reads a frame, and SimFrame is frozen.
    """

    @property
    def image(self) -> np.ndarray | None: ...
    @property
    def proximity_range(self) -> float: ...
    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def z(self) -> float: ...
    @property
    def yaw(self) -> float: ...
    @property
    def forward_speed(self) -> float: ...
    @property
    def yaw_rate(self) -> float: ...


class VehicleModel(Protocol):
    """step(dt, (speed m/s, yaw rate rad/s left positive) or None for the autopilot)."""

    def step(self, dt: float, command: tuple[float, float] | None) -> VehicleFrame: ...


class HistogramSource(Protocol):
    """Camera-board histogram extractor: rgb image → {region: (num_patches, bins)}."""

    def __call__(self, image: np.ndarray) -> dict[str, tuple[int, list[float]]]: ...


@dataclass
class EmulatorConfig:
    """Link, ids and sensor conventions of the emulated DelFly."""

    link: str = 'udpin:127.0.0.1:14555'
    system_id: int = 1
    gcs_system: int = 255
    rate_hz: float = 10.0
    image_format: str = 'jpeg'  # jpeg | raw | none
    jpeg_quality: int = 85
    command_timeout: float = 0.5
    proximity_min_cm: int = 2
    proximity_max_cm: int = 60
    limits: CommandLimits = field(default_factory=CommandLimits)
    signing_key: bytes | None = field(default=None, repr=False)
    heartbeat_timeout: float = 2.0
    # Telemetry an autopilot sends: local_position (ATTITUDE + LOCAL_POSITION_NED + VFR_HUD),
    # vfr_hud (ATTITUDE + VFR_HUD, no position estimate) or attitude (ATTITUDE only).
    odometry: str = 'local_position'
    dictionary_id: str = ''  # fingerprint the camera board sends with its histograms


ODOMETRY_MODES = ('local_position', 'vfr_hud', 'attitude')


@dataclass
class EmulatorStats:
    """Counts the tests and the log look at."""

    steps: int = 0
    images_sent: int = 0
    histograms_sent: int = 0
    commands_received: int = 0
    commands_foreign: int = 0
    autopilot_steps: int = 0
    last_frame: VehicleFrame | None = None


class DelflyEmulator:
    """Steps the model on the link's I/O thread at rate_hz and speaks MAVLink for it."""

    def __init__(
        self,
        config: EmulatorConfig,
        model: VehicleModel,
        histograms: HistogramSource | None = None,
    ) -> None:
        if config.image_format not in ('jpeg', 'raw', 'none'):
            raise ValueError(f'image_format must be jpeg, raw or none: {config.image_format!r}')
        if not config.rate_hz > 0:
            raise ValueError('rate_hz must be positive')
        if config.odometry not in ODOMETRY_MODES:
            raise ValueError(f'odometry must be one of {ODOMETRY_MODES}: {config.odometry!r}')
        self.config = config
        self.model = model
        self.histograms = histograms
        self.stats = EmulatorStats()
        self._lock = threading.Lock()
        self._command: Setpoint | None = None
        self._command_time = -math.inf
        self._boot = time.monotonic()
        self._last_step: float | None = None
        self._frame_counter = 0
        self.link = MavlinkLink(
            LinkConfig(
                url=config.link,
                system_id=config.system_id,
                component_id=COMP_ID_AUTOPILOT,
                target_system=config.gcs_system,
                heartbeat_timeout=config.heartbeat_timeout,
                heartbeat_type=mavlink2.MAV_TYPE_FLAPPING_WING,
                heartbeat_autopilot=mavlink2.MAV_AUTOPILOT_GENERIC,
                signing_key=config.signing_key,
                extra_components=(COMP_ID_CAMERA,),
            ),
            on_frame=self._on_frame,
        )
        self.link.add_periodic(1.0, self._camera_heartbeat)
        self.link.add_periodic(1.0 / config.rate_hz, self._step)

    def start(self) -> None:
        """Open the link and start flying."""
        self.link.start()

    def stop(self) -> None:
        """Stop flying and close the link."""
        self.link.stop()

    # -- inbound --------------------------------------------------------------------------------

    def _on_frame(self, frame: Frame) -> None:
        message = frame.message
        limits = self.config.limits
        if isinstance(message, mavlink2.MAVLink_manual_control_message):
            if message.target != self.config.system_id:
                self.stats.commands_foreign += 1
                return
            setpoint = from_manual_control(message.x, message.r, limits)
        elif isinstance(message, mavlink2.MAVLink_set_attitude_target_message):
            if message.target_system != self.config.system_id:
                self.stats.commands_foreign += 1
                return
            setpoint = from_attitude_target(list(message.q), message.body_yaw_rate, limits)
        else:
            return
        with self._lock:
            self._command = setpoint
            self._command_time = time.monotonic()
            self.stats.commands_received += 1

    def latest_command(self) -> Setpoint | None:
        """The command the model flies now (None: on-board autopilot)."""
        with self._lock:
            if time.monotonic() - self._command_time > self.config.command_timeout:
                return None
            return self._command

    # -- outbound -------------------------------------------------------------------------------

    def _camera_heartbeat(self, now: float) -> None:
        del now
        self.link.send(
            lambda c: c.heartbeat_encode(
                mavlink2.MAV_TYPE_CAMERA,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            ),
            component_id=COMP_ID_CAMERA,
        )

    def _step(self, now: float) -> None:
        dt = 1.0 / self.config.rate_hz if self._last_step is None else now - self._last_step
        self._last_step = now
        dt = min(max(dt, 1e-3), 0.5)
        command = self.latest_command()
        frame = self.model.step(
            dt, None if command is None else (command.linear_x, command.angular_z)
        )
        self.stats.steps += 1
        self.stats.autopilot_steps += command is None
        self.stats.last_frame = frame
        self._send_telemetry(frame, int((now - self._boot) * 1000))
        if frame.image is not None:
            self._send_camera(frame.image, int((now - self._boot) * 1e6))

    def _send_telemetry(self, frame: VehicleFrame, boot_ms: int) -> None:
        cfg = self.config
        # The model is ENU (x east, yaw from x towards y); MAVLink wants NED and FRD.
        yaw_ned = math.atan2(math.cos(frame.yaw), math.sin(frame.yaw))
        v_east = frame.forward_speed * math.cos(frame.yaw)
        v_north = frame.forward_speed * math.sin(frame.yaw)
        self.link.send(
            lambda c: c.attitude_encode(boot_ms, 0.0, 0.0, yaw_ned, 0.0, 0.0, -frame.yaw_rate)
        )
        if cfg.odometry == 'local_position':
            self.link.send(
                lambda c: c.local_position_ned_encode(
                    boot_ms, frame.y, frame.x, -frame.z, v_north, v_east, 0.0
                )
            )
        if cfg.odometry in ('local_position', 'vfr_hud'):
            heading = int(round(math.degrees(yaw_ned))) % 360
            self.link.send(
                lambda c: c.vfr_hud_encode(
                    frame.forward_speed, abs(frame.forward_speed), heading, 50, frame.z, 0.0
                )
            )
        current = range_to_centimetres(
            frame.proximity_range, cfg.proximity_min_cm, cfg.proximity_max_cm
        )
        self.link.send(
            lambda c: c.distance_sensor_encode(
                boot_ms,
                cfg.proximity_min_cm,
                cfg.proximity_max_cm,
                current,
                mavlink2.MAV_DISTANCE_SENSOR_INFRARED,
                0,
                mavlink2.MAV_SENSOR_ROTATION_NONE,
                0,
            )
        )

    def _send_camera(self, image: np.ndarray, time_usec: int) -> None:
        cfg = self.config
        self._frame_counter = (self._frame_counter + 1) % 65536
        if cfg.image_format != 'none':
            kind = JPEG if cfg.image_format == 'jpeg' else RAW8U
            try:
                transfer = encode_image(image, kind, cfg.jpeg_quality)
            except ImageDecodeError as exc:
                _LOG.warning('image not sent: %s', exc)
                return
            self.link.send(transfer.handshake_message, component_id=COMP_ID_CAMERA)
            for seqnr, chunk in enumerate(transfer.chunks):
                # partial, not a lambda with defaults: mypy cannot type the latter.
                self.link.send(
                    partial(MAVLink.encapsulated_data_encode, seqnr=seqnr, data=chunk),
                    component_id=COMP_ID_CAMERA,
                )
            self.stats.images_sent += 1
        if self.histograms is None:
            return
        for region, (num_patches, bins) in self.histograms(image).items():
            try:
                name, data = encode_histogram(region, num_patches, bins, cfg.dictionary_id)
            except MappingError as exc:
                _LOG.warning('histogram not sent: %s', exc)
                continue
            self.link.send(
                partial(
                    MAVLink.debug_float_array_encode,
                    time_usec=time_usec,
                    name=name,
                    array_id=self._frame_counter,
                    data=data,
                ),
                component_id=COMP_ID_CAMERA,
            )
        self.stats.histograms_sent += 1


def learner_histogram_source(dictionary_path: str) -> tuple[HistogramSource, str]:
    """Camera-board histograms from delfly_ssl_learner's extractor and a dictionary file."""
    from delfly_ssl_learner.core.histogram import ON_BOARD_GRID, HistogramExtractor
    from delfly_ssl_learner.core.textons import load_dictionary

    dictionary = load_dictionary(dictionary_path)
    extractor = HistogramExtractor(dictionary, grid=ON_BOARD_GRID)  # the board's N = 70

    def compute(image: np.ndarray) -> dict[str, tuple[int, list[float]]]:
        return {
            name: (hist.num_patches, [float(b) for b in hist.bins])
            for name, hist in extractor.compute(image, 'rgb8').items()
        }

    return compute, dictionary.dictionary_id


def argument_parser(description: str) -> argparse.ArgumentParser:
    """The emulator process's flags for the MAVLink side; the caller adds its vehicle's."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument('--link', default=EmulatorConfig.link)
    parser.add_argument('--system-id', type=int, default=1)
    parser.add_argument('--rate', type=float, default=10.0, help='steps per second')
    parser.add_argument('--image-format', choices=('jpeg', 'raw', 'none'), default='jpeg')
    parser.add_argument('--dictionary', default='', help='texton dictionary for histograms')
    parser.add_argument('--signing-key-file', default='')
    parser.add_argument(
        '--odometry',
        choices=ODOMETRY_MODES,
        default='local_position',
        help='telemetry the autopilot sends (vfr_hud, attitude: no position estimate)',
    )
    parser.add_argument(
        '--no-fingerprint',
        action='store_true',
        help='camera board sends histograms without the dictionary fingerprint',
    )
    parser.add_argument('--duration', type=float, default=0.0, help='seconds, 0: forever')
    return parser


def run(args: argparse.Namespace, model: VehicleModel) -> int:
    """Fly `model` over the link `args` (of argument_parser) name until --duration or Ctrl-C."""
    logging.basicConfig(level=logging.INFO, format='%(asctime)s %(name)s %(message)s')
    key = load_signing_key(args.signing_key_file) if args.signing_key_file else None
    histograms = None
    dictionary_id = ''
    if args.dictionary:
        histograms, dictionary_id = learner_histogram_source(args.dictionary)
        _LOG.info('camera board sends histograms of dictionary %s', dictionary_id)
    emulator = DelflyEmulator(
        EmulatorConfig(
            link=args.link,
            system_id=args.system_id,
            rate_hz=args.rate,
            image_format=args.image_format,
            signing_key=key,
            odometry=args.odometry,
            dictionary_id='' if args.no_fingerprint else dictionary_id,
        ),
        model,
        histograms,
    )
    emulator.start()
    deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
    try:
        while time.monotonic() < deadline:
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
    return 0
