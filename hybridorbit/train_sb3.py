"""`python -m hybridorbit.train_sb3`: the command line of `hybridorbit.cli.train_sb3`."""

from hybridorbit.cli.train_sb3 import main

if __name__ == "__main__":
    raise SystemExit(main())
