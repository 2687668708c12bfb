"""Pointing service (see service.py)."""
