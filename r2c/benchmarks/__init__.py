"""r2c.benchmarks."""
