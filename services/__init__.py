"""AMPS services: thin Zenoh processes around the pure cores in `amps`."""
