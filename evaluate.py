"""Evaluate a policy: ``python evaluate.py --policy NAME --scenario NAME --episodes K --seed S --out DIR``."""

from baselines.evaluation.evaluate import main

if __name__ == "__main__":
    main()
