"""`python -m hybridorbit.seeds`: the command line of `hybridorbit.cli.seeds`."""

from hybridorbit.cli.seeds import main

if __name__ == "__main__":
    raise SystemExit(main())
