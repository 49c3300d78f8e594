"""r2c.data."""
