"""r2c.model: the NAFNet restorer and its named configurations."""

from r2c.model.nafnet import (
    DEFAULT_PRESET,
    PRESETS,
    NAFNet,
    NAFNetConfig,
    build_nafnet,
    deepen_state,
    load_image_weights,
    preset_name,
    resolve_config,
    slim_state,
)

__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "NAFNet",
    "NAFNetConfig",
    "build_nafnet",
    "deepen_state",
    "load_image_weights",
    "preset_name",
    "resolve_config",
    "slim_state",
]
