"""AMPS bus messages: msgspec Structs defined once, with their topics, codec and JSON Schemas."""

from amps.schemas.messages import *  # noqa: F401,F403
