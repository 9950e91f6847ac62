"""MAVLink image transmission protocol: DATA_TRANSMISSION_HANDSHAKE + ENCAPSULATED_DATA.

The camera board announces each image with a handshake (type, size, width, height, packets),
then sends `packets` chunks of 253 bytes numbered by seqnr. Images with a lost chunk are
dropped and counted, never published half-filled. RAW8U images of width*height bytes are
mono8; of 3*width*height bytes they are rgb8 (a convention of this project).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import HwBridgeError
from .dialect import ENCAPSULATED_CHUNK, MAVLink, mavlink2

JPEG = mavlink2.MAVLINK_DATA_STREAM_IMG_JPEG
RAW8U = mavlink2.MAVLINK_DATA_STREAM_IMG_RAW8U
PNG = mavlink2.MAVLINK_DATA_STREAM_IMG_PNG
_COMPRESSED = {
    JPEG,
    PNG,
    mavlink2.MAVLINK_DATA_STREAM_IMG_BMP,
    mavlink2.MAVLINK_DATA_STREAM_IMG_PGM,
}
MAX_IMAGE_BYTES = 65535 * ENCAPSULATED_CHUNK


class ImageDecodeError(HwBridgeError, ValueError):
    """A complete transfer whose bytes are not an image of the announced size."""


@dataclass(frozen=True)
class DecodedImage:
    """Pixels as ROS wants them: encoding 'rgb8' (H×W×3) or 'mono8' (H×W)."""

    encoding: str
    pixels: NDArray[np.uint8]
    transfer_id: int


@dataclass
class ImageCounters:
    """Outcome of every announced transfer."""

    completed: int = 0
    incomplete: int = 0
    decode_failed: int = 0
    orphan_packets: int = 0
    bad_handshakes: int = 0


class ImageReassembler:
    """Receiver state machine; feed it handshakes and chunks, collect finished images."""

    def __init__(self, timeout: float = 1.0) -> None:
        self.timeout = timeout
        self.counters = ImageCounters()
        self._handshake: mavlink2.MAVLink_data_transmission_handshake_message | None = None
        self._chunks: dict[int, bytes] = {}
        self._started = 0.0
        self._transfers = 0

    def handshake(
        self, message: mavlink2.MAVLink_data_transmission_handshake_message, now: float
    ) -> None:
        """A new image is announced; an unfinished previous one is dropped."""
        self._abandon()
        size, packets = message.size, message.packets
        if (
            size <= 0
            or packets <= 0
            or message.width <= 0
            or message.height <= 0
            or packets != -(-size // ENCAPSULATED_CHUNK)
            or (message.payload not in (0, ENCAPSULATED_CHUNK))
        ):
            self.counters.bad_handshakes += 1
            return
        self._handshake = message
        self._chunks = {}
        self._started = now
        self._transfers += 1

    def chunk(
        self, message: mavlink2.MAVLink_encapsulated_data_message, now: float
    ) -> DecodedImage | None:
        """Store one chunk; returns the image when it was the last one missing."""
        hs = self._handshake
        if hs is not None and now - self._started > self.timeout:
            self._abandon()
            hs = None
        if hs is None or message.seqnr >= hs.packets:
            self.counters.orphan_packets += 1
            return None
        if message.seqnr in self._chunks:
            # seqnr restarts with every image: a repeat means the next image's handshake was
            # lost and this chunk belongs to it, so neither image can be trusted.
            self._abandon()
            self.counters.orphan_packets += 1
            return None
        self._chunks[message.seqnr] = bytes(message.data)
        if len(self._chunks) < hs.packets:
            return None
        data = b''.join(self._chunks[i] for i in range(hs.packets))[: hs.size]
        self._handshake = None
        self._chunks = {}
        try:
            image = decode_image(hs.type, data, hs.width, hs.height, self._transfers)
        except ImageDecodeError:
            self.counters.decode_failed += 1
            raise
        self.counters.completed += 1
        return image

    def _abandon(self) -> None:
        if self._handshake is not None:
            self.counters.incomplete += 1
        self._handshake = None
        self._chunks = {}


def decode_image(
    kind: int, data: bytes, width: int, height: int, transfer_id: int
) -> DecodedImage:
    """Bytes of one transfer → pixels; compressed formats go through OpenCV."""
    if kind == RAW8U:
        pixels: NDArray[np.uint8]
        if len(data) == width * height:
            pixels = np.frombuffer(data, np.uint8).reshape(height, width)
            return DecodedImage('mono8', pixels, transfer_id)
        if len(data) == width * height * 3:
            pixels = np.frombuffer(data, np.uint8).reshape(height, width, 3)
            return DecodedImage('rgb8', pixels, transfer_id)
        raise ImageDecodeError(f'raw image of {len(data)} bytes is not {width}x{height}')
    if kind not in _COMPRESSED:
        raise ImageDecodeError(f'unsupported image type {kind}')
    import cv2  # lazily: UDP users without images never need OpenCV

    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ImageDecodeError('compressed image does not decode')
    if raw.shape[0] != height or raw.shape[1] != width:
        raise ImageDecodeError(f'image is {raw.shape[1]}x{raw.shape[0]}, not {width}x{height}')
    # IMREAD_UNCHANGED keeps a 16-bit PNG 16-bit: it is neither mono8 nor rgb8.
    if raw.dtype != np.uint8:
        raise ImageDecodeError(f'image has {raw.dtype} samples, not 8-bit')
    decoded = raw.astype(np.uint8, copy=False)  # no copy: the dtype is uint8 already
    if decoded.ndim == 2:
        return DecodedImage('mono8', decoded, transfer_id)
    code = cv2.COLOR_BGRA2RGB if decoded.shape[2] == 4 else cv2.COLOR_BGR2RGB
    # cvtColor keeps uint8; its stubs only say "some array".
    rgb = cv2.cvtColor(decoded, code).astype(np.uint8, copy=False)
    return DecodedImage('rgb8', rgb, transfer_id)


@dataclass(frozen=True)
class ImageTransfer:
    """Sender side: the handshake fields and the chunks that follow it."""

    kind: int
    size: int
    width: int
    height: int
    quality: int
    chunks: tuple[bytes, ...]

    def handshake_message(
        self, codec: MAVLink
    ) -> mavlink2.MAVLink_data_transmission_handshake_message:
        """The DATA_TRANSMISSION_HANDSHAKE that announces this transfer (chunks follow it)."""
        return codec.data_transmission_handshake_encode(
            self.kind,
            self.size,
            self.width,
            self.height,
            len(self.chunks),
            ENCAPSULATED_CHUNK,
            self.quality,
        )


def encode_image(pixels: np.ndarray, kind: int = JPEG, quality: int = 85) -> ImageTransfer:
    """rgb8 (H×W×3) or mono8 (H×W) pixels → a transfer ready to send."""
    if pixels.dtype != np.uint8 or pixels.ndim not in (2, 3):
        raise ImageDecodeError('expected uint8 H×W or H×W×3 pixels')
    height, width = pixels.shape[:2]
    if kind == RAW8U:
        data = np.ascontiguousarray(pixels).tobytes()
    elif kind in (JPEG, PNG):
        import cv2

        bgr = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR) if pixels.ndim == 3 else pixels
        ext = '.jpg' if kind == JPEG else '.png'
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if kind == JPEG else []
        ok, encoded = cv2.imencode(ext, bgr, params)
        if not ok:
            raise ImageDecodeError('OpenCV could not encode the image')
        data = encoded.tobytes()
    else:
        raise ImageDecodeError(f'unsupported image type {kind}')
    if len(data) > MAX_IMAGE_BYTES:
        raise ImageDecodeError('image too large for the transmission protocol')
    chunks = tuple(
        data[i : i + ENCAPSULATED_CHUNK].ljust(ENCAPSULATED_CHUNK, b'\x00')
        for i in range(0, len(data), ENCAPSULATED_CHUNK)
    )
    return ImageTransfer(kind, len(data), width, height, int(quality), chunks)
