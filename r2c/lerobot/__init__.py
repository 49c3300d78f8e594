"""R2C inside LeRobot: a processor step that restores a shifted camera's view before the policy sees it.

``import r2c.lerobot`` registers :class:`R2CRestoreStep` in LeRobot's ``ProcessorStepRegistry`` as
``"r2c_restore"``, so a policy preprocessor saved with the step (``policy_preprocessor.json``) loads again with
``PolicyProcessorPipeline.from_pretrained`` / ``make_pre_post_processors`` in any process that imported this
package first. Unlike :mod:`r2c.runtime` this package needs LeRobot (and so torch): it is part of the toolkit.
"""

from __future__ import annotations

from r2c.errors import R2CError

try:
    import lerobot.processor  # noqa: F401  (the step subclasses its ObservationProcessorStep)
except ImportError as err:  # the robot-only install has no LeRobot
    raise R2CError(
        f"r2c.lerobot needs LeRobot >= 0.6.1 ({err}); install r2c's toolkit extra: pip install 'r2c[toolkit]'."
    ) from err

from r2c.lerobot.step import REGISTRY_NAME, R2CRestoreStep

__all__ = ["REGISTRY_NAME", "R2CRestoreStep"]
