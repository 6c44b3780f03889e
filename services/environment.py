"""The environment service: `python -m amps.services.environment` or `amps service environment`."""

from amps.services.cli import main_for

main = main_for("environment")

if __name__ == "__main__":
    raise SystemExit(main())
