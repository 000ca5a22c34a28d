"""What every trainer shares: the session around a run (callbacks, checkpoints on exit)."""
