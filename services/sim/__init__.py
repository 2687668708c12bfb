"""Hardware simulators and the one-command simulated system (see cli.py)."""
