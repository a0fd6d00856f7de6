"""Device twins: emulators that speak the real devices' bytes through pseudo-terminals."""
