"""identify — offline identification of sensor-error statistics from recordings (not yet built)."""
