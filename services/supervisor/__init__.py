"""The per-host supervisor (`tracker up <host profile>`) and the secure profile."""
