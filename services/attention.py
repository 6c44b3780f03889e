"""The attention service: `python -m amps.services.attention` or `amps service attention`."""

from amps.services.cli import main_for

main = main_for("attention")

if __name__ == "__main__":
    raise SystemExit(main())
