"""Estimator service (see service.py)."""
