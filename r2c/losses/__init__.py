"""r2c.losses."""
