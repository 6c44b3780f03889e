"""Floor 1, the algorithm: the task, the learner, policy shaping, the oracle, attention sources,
counter-based randomness and the one step loop over lanes. numpy only: no bus, no file, no clock,
no message (docs/design.md, "Floors")."""
