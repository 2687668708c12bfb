"""Benchmarks: they print figures (and write plots), never pass or fail on timing."""
