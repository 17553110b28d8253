"""`python -m hybridorbit.sweep`: the command line of `hybridorbit.cli.sweep`."""

from hybridorbit.cli.sweep import main

if __name__ == "__main__":
    raise SystemExit(main())
