"""The LeRobot env type ``r2c_libero``: ``--env.type=libero`` with a moved agentview camera and a CoRe view.

Registered in LeRobot's ``EnvConfig`` choices when this module is imported; the ``lerobot_env_r2c`` plugin
distribution (``plugins/lerobot_env_r2c``) imports it, and LeRobot's scripts import every installed
``lerobot_env_*`` distribution, so with both installed::

    lerobot-eval --policy.path=lerobot/pi05_libero --env.type=r2c_libero --env.task=libero_object \\
        --env.shift=0.5 --env.view=r2c-ref --eval.n_episodes=20 --eval.batch_size=1 --output_dir=OUT

Every field of LeRobot's ``LiberoEnv`` config keeps its meaning and default; see
:mod:`r2c.lerobot.libero_env` for the added ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
from lerobot.envs.configs import EnvConfig
from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig

from r2c.errors import R2CError
from r2c.lerobot.libero_env import POSES, VIEWS, ShiftedLiberoEnv

ENV_TYPE = "r2c_libero"


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class R2CLiberoEnvConfig(LiberoEnvConfig):
    """LeRobot's LIBERO env config plus the camera move and the view the policy gets.

    Attributes:
        shift: metres the agentview camera moves from its nominal centre (seeded direction, aimed at the table).
        view: what the policy sees in place of the agentview image: one of ``nominal``, ``raw``, ``rerender``,
            ``telea``, ``r2c``, ``r2c-ref``.
        pose: ``true`` (the simulator's camera pose) or ``estimated`` (from the images and depth).
        camera_family: ``shift`` (``shift`` metres in a seeded direction, aimed at the table) or one of
            LIBERO-Plus's camera perturbations drawn from its ranges: ``orbit`` (azimuth 1-75 deg, optional 15 deg
            elevation about its pivot), ``distance`` (1.15-2x farther), ``yawpitch`` (2-10 deg turns in place).
        camera_seed: seeds the camera's direction of move (the same episodes for every view).
        model: R2C ONNX file for ``r2c`` / ``r2c-ref`` (default: the shipped models).
        fallback_model: image-only model for frames with no usable reference (``r2c-ref``).
        references: folder of nominal-camera PNG frames; unset: rendered at initial states 45-49.
        reference_count: references offered to the reference picker and the pose estimator.
        episode_log: JSONL file that gets one line per finished episode (success, target, objects lifted,
            placed and pushed, failure type); unset, nothing is written.
        first_state: the initial state of each task's first episode; ``--eval.n_episodes=N`` then runs states
            ``first_state .. first_state + N - 1``, so a finished evaluation can be extended by new episodes.
        camera_height, camera_width: pixels of the agentview camera for the re-render views (unset: the
            observation's): the moved view is re-rendered, restored and its pose estimated at this size, then
            resized to the observation size (as a robot's camera frames are for its policy).
    """

    shift: float = 0.0
    view: str = "nominal"
    pose: str = "true"
    camera_family: str = "shift"
    camera_seed: int = 0
    model: str | None = None
    fallback_model: str | None = None
    references: str | None = None
    reference_count: int = 4
    episode_log: str | None = None
    first_state: int = 0
    camera_height: int | None = None
    camera_width: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.view not in VIEWS:
            raise R2CError(f"unknown --env.view '{self.view}'; choose one of: {', '.join(VIEWS)}.")
        # `--env.pose=true` arrives as YAML's boolean true (and draccus may hand it on as the string "True").
        self.pose = str(self.pose).lower()
        if self.pose not in POSES:
            raise R2CError(f"unknown --env.pose '{self.pose}'; choose one of: {', '.join(POSES)}.")
        from r2c.libero.shifts import FAMILIES

        if self.camera_family not in FAMILIES:
            raise R2CError(
                f"unknown --env.camera_family '{self.camera_family}'; choose one of: {', '.join(FAMILIES)}."
            )
        if self.first_state < 0:
            raise R2CError(f"--env.first_state must be 0 or more, got {self.first_state}.")
        for name in ("camera_height", "camera_width"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 8):
                raise R2CError(f"--env.{name} must be a whole number of pixels, at least 8, got {value!r}.")

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        kwargs = super().gym_kwargs
        kwargs.update(
            shift=self.shift, view=self.view, pose=self.pose, camera_family=self.camera_family,
            camera_seed=self.camera_seed, model=self.model,
            fallback_model=self.fallback_model, references=self.references, reference_count=self.reference_count,
            episode_log=self.episode_log, first_state=self.first_state,
            camera_height=self.camera_height, camera_width=self.camera_width,
        )  # fmt: skip
        return kwargs

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
        """``{suite: {task_id: vector env}}`` as LeRobot's LIBERO config returns, with :class:`ShiftedLiberoEnv`."""
        from lerobot.envs.libero import _get_suite, _select_task_ids
        from lerobot.envs.utils import _LazyAsyncVectorEnv, parse_camera_names

        if not isinstance(n_envs, int) or n_envs < 1:
            raise R2CError(f"n_envs must be a positive integer, got {n_envs}.")
        kwargs = dict(self.gym_kwargs)
        task_ids = kwargs.pop("task_ids", None)
        cameras = parse_camera_names(self.camera_name)
        out: dict[str, dict[int, Any]] = {}
        for suite_name in [s.strip() for s in str(self.task).split(",") if s.strip()]:
            suite = _get_suite(suite_name)
            envs: dict[int, Any] = {}
            spaces: tuple[Any, Any, Any] | None = None
            for tid in _select_task_ids(len(suite.tasks), task_ids):
                fns = [
                    partial(
                        ShiftedLiberoEnv, suite, tid, suite_name, camera_name=cameras, init_states=self.init_states,
                        episode_length=self.episode_length, episode_index=i, n_envs=n_envs,
                        control_mode=self.control_mode, camera_name_mapping=self.camera_name_mapping, **kwargs,
                    )
                    for i in range(n_envs)
                ]
                if use_async_envs and n_envs > 1:
                    lazy = _LazyAsyncVectorEnv(fns, *(spaces or (None, None, None)))
                    spaces = spaces or (lazy.observation_space, lazy.action_space, lazy.metadata)
                    envs[tid] = lazy
                else:
                    envs[tid] = gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
            out[suite_name] = envs
        return out
