"""`python -m hybridorbit.run`: the command line of `hybridorbit.cli.run`."""

from hybridorbit.cli.run import main

if __name__ == "__main__":
    raise SystemExit(main())
