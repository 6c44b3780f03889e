"""Reading, verifying, playing and resuming AMPS MCAP recordings."""
