"""Teacher demonstrations: ``python demos.py --scenario small --teacher oracle --episodes 200 --workers 2``."""

from baselines.training.demos import main

if __name__ == "__main__":
    main()
