"""Wire codecs: beacon frames, gimbal link, VISCA (pure, no I/O)."""
