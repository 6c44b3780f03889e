"""The learner service: `python -m services.learner` or `amps service learner`."""

from services.cli import main_for

main = main_for("learner")

if __name__ == "__main__":
    raise SystemExit(main())
