"""``python -m sitl_mock``: same as the ``sitl-mock`` console script."""

from sitl_mock.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
