"""`python -m hybridorbit.tables`: the command line of `hybridorbit.cli.tables`."""

from hybridorbit.cli.tables import main

if __name__ == "__main__":
    raise SystemExit(main())
