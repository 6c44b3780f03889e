"""Floor 3, the engine: the service cores speaking messages (nodes.py, cores.py), the one table of
services (topology.py), the recording format (storage.py), the Zenoh session (bus.py), the shared
flag types (flags.py) and what a session looks like in Foxglove (scene.py)."""
