"""The environment service: `python -m services.environment` or `amps service environment`."""

from services.cli import main_for

main = main_for("environment")

if __name__ == "__main__":
    raise SystemExit(main())
