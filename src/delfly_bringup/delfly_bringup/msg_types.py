"""The primitive field types of ROS 2 .msg files, written once for the code that reads
definitions as text (cli/interface.py, view/schemas.py) and the code that fills messages
(cli/message_fields.py), so the three agree on what is a primitive."""

INTEGER_TYPES = frozenset('int8 uint8 int16 uint16 int32 uint32 int64 uint64'.split())
FLOAT_TYPES = frozenset({'float32', 'float64'})
PRIMITIVES = INTEGER_TYPES | FLOAT_TYPES | {'bool', 'byte', 'char', 'string', 'wstring'}
