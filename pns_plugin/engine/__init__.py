"""Training and evaluation without argparse: configs, trainer, evaluation, distributed, metrics, checkpoints, models."""
