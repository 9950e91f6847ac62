"""The one place that chooses the MAVLink dialect, so every module speaks MAVLink 2 `common`."""

import os

os.environ.setdefault('MAVLINK20', '1')

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

__all__ = [
    'COMP_ID_AUTOPILOT',
    'COMP_ID_CAMERA',
    'DEBUG_FLOAT_ARRAY_LEN',
    'ENCAPSULATED_CHUNK',
    'HEADER_LEN_V1',
    'HEADER_LEN_V2',
    'IFLAG_SIGNED',
    'MAVError',
    'MAVLink',
    'MAVLinkMessage',
    'MESSAGE_TYPES',
    'PROTOCOL_MARKER_V1',
    'PROTOCOL_MARKER_V2',
    'SIGNATURE_LEN',
    'mavlink2',
    'new_codec',
    'x25crc',
]

MAVLink = mavlink2.MAVLink
MAVLinkMessage = mavlink2.MAVLink_message
MAVError = mavlink2.MAVError

PROTOCOL_MARKER_V1 = mavlink2.PROTOCOL_MARKER_V1
PROTOCOL_MARKER_V2 = mavlink2.PROTOCOL_MARKER_V2
HEADER_LEN_V1 = mavlink2.HEADER_LEN_V1
HEADER_LEN_V2 = mavlink2.HEADER_LEN_V2
SIGNATURE_LEN = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
MESSAGE_TYPES = mavlink2.mavlink_map
x25crc = mavlink2.x25crc

# Component ids used on the DelFly: the autopilot and the stereo/camera board.
COMP_ID_AUTOPILOT = mavlink2.MAV_COMP_ID_AUTOPILOT1
COMP_ID_CAMERA = mavlink2.MAV_COMP_ID_CAMERA
# Size of one ENCAPSULATED_DATA payload chunk (image transmission protocol).
ENCAPSULATED_CHUNK = 253
# DEBUG_FLOAT_ARRAY carries 58 floats.
DEBUG_FLOAT_ARRAY_LEN = 58


def new_codec(system_id: int, component_id: int) -> MAVLink:
    """A pymavlink codec used only to pack and decode, never to do I/O itself."""
    codec = MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    codec.robust_parsing = True
    return codec
