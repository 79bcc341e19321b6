"""What one measurement says: sensor physics and the GTSAM factors (no file I/O)."""
