"""`python -m hybridorbit.assess`: the command line of `hybridorbit.cli.assess`."""

from hybridorbit.cli.assess import main

if __name__ == "__main__":
    raise SystemExit(main())
