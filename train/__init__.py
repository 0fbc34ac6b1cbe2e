"""Stable-Baselines3 training and evaluation with and without the shield (see README)."""
