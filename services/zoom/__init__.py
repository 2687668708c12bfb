"""Zoom service: slant range -> VISCA zoom camera (see service.py)."""
