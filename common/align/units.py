"""Shared constants of the field set-up cores."""

import math

DEG = math.pi / 180.0
