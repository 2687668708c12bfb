"""Flight-log tools: `tracker log info | replay | export` (see cli.py)."""
