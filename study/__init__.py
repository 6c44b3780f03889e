"""The user study, end to end (docs/design.md, "The study"): participant sessions with the web
teacher, the survey, simulated participants, and the paper's analysis of a study folder."""
