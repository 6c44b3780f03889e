"""The learner service: `python -m amps.services.learner` or `amps service learner`."""

from amps.services.cli import main_for

main = main_for("learner")

if __name__ == "__main__":
    raise SystemExit(main())
