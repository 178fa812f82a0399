"""BenchMARL tasks over swarm-mj physics: ``SwarmMjTask.DISCOVERY / FLOCKING / PURSUIT /
TRANSPORT``, and ``benchmarl_task(name)`` for any registered task (a plugin's included).

BenchMARL's own ``Experiment`` runs its algorithms (IPPO, MAPPO, MASAC, QMIX, ...) on the
TorchRL env of ``swarm_mj.torchrl``::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from swarm_mj.benchmarl import SwarmMjTask

    task = SwarmMjTask.DISCOVERY.get_task(config={"n_agents": 4, "max_steps": 100})
    Experiment(task, MappoConfig.get_from_yaml(), MlpConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml()).run()

A task's config is any set of ``swarm_mj.make_env`` keywords (``n_agents``, ``max_steps``,
``robot``, ``lidar_rays``, task fields such as ``n_targets``); what is not given takes the
defaults of ``SwarmMjTaskConfig`` and then of ``make_env``. BenchMARL itself sets the number
of worlds, the seed and the action kind (``ExperimentConfig.prefer_continuous_actions``),
so ``num_envs``, ``seed`` and ``discrete_actions`` are refused in the config.

A mixed team (``config={"robots": {"disc": 2, "diffdrive": 2}}``, or ``"robot":
"disc:2,diffdrive:2"``) is one BenchMARL group per robot kind (``group_map``: ``{"disc":
["agent_0", "agent_1"], "diffdrive": ["agent_2", "agent_3"]}``), each with its own
observation and action specs, so BenchMARL trains one policy per kind. No yaml file
is needed: ``get_task()`` without a config and ``get_from_yaml()`` both give the defaults.

Needs the ``benchmarl`` extra: ``pip install -e '.[benchmarl]'``.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

from swarm_mj.errors import UnknownKeyError, UserError

try:
    from benchmarl.environments.common import Task, TaskClass
    from benchmarl.utils import _read_yaml_config
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise UserError(
        f"swarm_mj.benchmarl needs BenchMARL ({err.name} is missing): "
        "pip install -e '.[benchmarl]' (keeps torch==2.13.0)"
    ) from err

from swarm_mj.env import ENV_KEYS
from swarm_mj.tasks import get_task
from swarm_mj.team import canonical_team, load_team, team_spec
from swarm_mj.torchrl import SwarmTorchRLEnv

ENV_NAME = "swarm_mj"
"""The environment's name in BenchMARL (its logs and run folder names)."""

SET_BY_BENCHMARL = ("num_envs", "seed", "discrete_actions")


@dataclass(frozen=True)
class SwarmMjTaskConfig:
    """The defaults of every swarm-mj BenchMARL task; any other ``make_env`` keyword may be
    added to a task's config."""

    n_agents: int = 4
    """Robots per world."""
    max_steps: int = 200
    """Control steps per episode (also BenchMARL's evaluation rollout length)."""
    robot: str = "disc"
    """Built-in robot name or path to an MJCF robot file."""


def task_config(task: str, config: dict[str, Any] | None) -> dict[str, Any]:
    """The defaults updated with ``config``, every key checked against ``make_env``'s."""
    config = dict(config or {})
    refused = sorted(k for k in config if k in SET_BY_BENCHMARL)
    if refused:
        raise UserError(
            f"{', '.join(refused)} in a BenchMARL task config: BenchMARL sets these "
            "(ExperimentConfig's n_envs_per_worker and evaluation_episodes, the experiment's "
            "seed, ExperimentConfig.prefer_continuous_actions); drop them from the config"
        )
    task_fields = {f.name for f in dataclasses.fields(get_task(task).Config)}
    valid = ENV_KEYS | task_fields | {"n_agents", "robot", "robots"}
    unknown = sorted(set(config) - valid)
    if unknown:
        raise UnknownKeyError(
            f"unknown config key(s) {', '.join(map(repr, unknown))} for swarm-mj task "
            f"{task!r}; valid keys: {', '.join(sorted(valid - set(SET_BY_BENCHMARL)))}"
        )
    if "robots" in config:  # a team: its string, and its agent count unless given
        if "robot" in config:
            raise UserError("a BenchMARL task config gives robot or robots, not both")
        config["robot"], count = canonical_team(team_spec(config.pop("robots")))
        config.setdefault("n_agents", count)
    return {**dataclasses.asdict(SwarmMjTaskConfig()), **config}


class SwarmMjClass(TaskClass):
    """How BenchMARL builds a swarm-mj task: a ``SwarmTorchRLEnv`` of ``num_envs`` worlds."""

    @property
    def task_name(self) -> str:
        return self.name.lower()

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = copy.deepcopy(self.config)
        task = self.task_name
        return lambda: SwarmTorchRLEnv(
            task,
            num_envs=num_envs,
            seed=seed,
            device=device,
            discrete_actions=not continuous_actions,
            **config,
        )

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        robot = str(self.config.get("robot", SwarmMjTaskConfig.robot))
        team = load_team(robot, int(self.config.get("n_agents", SwarmMjTaskConfig.n_agents)))
        return all(kind.holonomic and kind.act_dim == 2 for kind in team.kinds)

    def has_render(self, env) -> bool:
        return False

    def max_steps(self, env) -> int:
        return int(self.config.get("max_steps", SwarmMjTaskConfig.max_steps))

    def group_map(self, env) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env):
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            if "info" in spec[group]:
                del spec[(group, "info")]
        return spec

    def info_spec(self, env):
        spec = env.full_observation_spec_unbatched.clone()
        groups = self.group_map(env)
        if not all("info" in spec[g] for g in groups):
            return None
        for group in groups:
            del spec[(group, "observation")]
        return spec

    def state_spec(self, env):
        return None

    def action_spec(self, env):
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env):
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


class SwarmMjTask(Task):
    """The swarm-mj tasks for BenchMARL; ``get_task(config={...})`` takes ``make_env``
    keywords."""

    DISCOVERY = None
    FLOCKING = None
    PURSUIT = None
    TRANSPORT = None

    @staticmethod
    def associated_class():
        return SwarmMjClass

    def get_task(self, config: dict[str, Any] | None = None) -> SwarmMjClass:
        return self.associated_class()(
            name=self.name, config=task_config(self.name.lower(), config)
        )

    def get_from_yaml(self, path: str | None = None) -> SwarmMjClass:
        """The task from a yaml file of ``make_env`` keywords, or the defaults without one
        (BenchMARL's install holds no swarm-mj files)."""
        return self.get_task(config=None if path is None else _read_yaml_config(path))


def benchmarl_task(task: str, config: dict[str, Any] | None = None) -> SwarmMjClass:
    """Any registered task as a BenchMARL task, a plugin's included (an enum cannot grow
    members for them): ``benchmarl_task("mytask", {"n_agents": 4})``."""
    get_task(task)  # the unknown-task error names the registered tasks
    return SwarmMjClass(name=task.upper(), config=task_config(task, config))
