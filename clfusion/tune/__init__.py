"""Tuning a strategy's parameters with Optuna, built on the experiment."""
