"""LeRobot plugin: importing it registers the ``r2c_libero`` env type (see ``r2c.lerobot.libero_config``)."""

from r2c.lerobot.libero_config import ENV_TYPE, R2CLiberoEnvConfig

__all__ = ["ENV_TYPE", "R2CLiberoEnvConfig"]
