"""Radio ingest service (see service.py)."""
