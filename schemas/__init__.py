"""AMPS bus messages: msgspec Structs defined once, with their topics, codec and JSON Schemas."""

from schemas.messages import *  # noqa: F401,F403
