"""r2c.model."""
