"""`tracker point`: manual pointing."""
