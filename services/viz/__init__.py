"""The viz service: the bus drawn live in Rerun (services/viz/service.py)."""
