"""The teacher service: `python -m amps.services.teacher` or `amps service teacher`."""

from amps.services.cli import main_for

main = main_for("teacher")

if __name__ == "__main__":
    raise SystemExit(main())
