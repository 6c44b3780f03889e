"""Floor 2, experiments in process: conditions over many runs (experiment.py), sweeps (sweep.py),
the statistics (stats.py) and the figures (plots.py). Above the core, beside the wire schema."""
