"""Logger service: every logged topic -> MRSLOG03 files (see service.py)."""
