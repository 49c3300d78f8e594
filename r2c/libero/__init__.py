"""r2c.libero."""
