"""`python -m hybridorbit.train`: the command line of `hybridorbit.cli.train`."""

from hybridorbit.cli.train import main

if __name__ == "__main__":
    raise SystemExit(main())
