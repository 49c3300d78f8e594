"""r2c.train."""
