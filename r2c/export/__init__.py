"""r2c.export."""
