"""r2c.evaluation."""
