"""A team: the robot of every agent, and the groups its kinds form.

A team is written as one string, the env config's ``robot`` field, so that every command
that takes ``--robot`` takes a team and every run folder and recording keeps it as it is::

    disc                      one kind: n_agents copies of the disc (today's form)
    disc:2,diffdrive:2        a mixed team: entries in agent order, ``NAME_OR_PATH[:COUNT]``
    disc,diffdrive,disc       one entry per agent (a count defaults to 1)

``make_env(task, robots={"disc": 2, "diffdrive": 2})`` (counts in agent order) or
``robots=["disc", "diffdrive", ...]`` (one name or path per agent) builds the same string
(``team_spec``). Entries that resolve to the same file are one kind: a team of one kind is
written as the plain name and is exactly today's env.

A group is the agents of one kind (convention 15): ``Team.groups`` maps each kind's model
name to its agent indices, in the order the kinds first appear. Two different files with
one model name (file stem) cannot form one team: the groups would share a name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm_mj.errors import ConfigError
from swarm_mj.robots import RobotModel, load_robot, resolve_robot_path

ENTRY_SEPARATOR = ","
COUNT_SEPARATOR = ":"


class TeamError(ConfigError):
    """A team spec that names no robots, miscounts its agents or mixes two kinds of one name."""


def team_spec(robots: str | Path | Mapping[str, int] | Sequence[str | Path]) -> str:
    """The team string of ``robots``: a mapping name or path -> count (agent order), a list
    of names or paths (one per agent), or a team string as it is."""
    if isinstance(robots, (str, Path)):
        return str(robots)
    if isinstance(robots, Mapping):
        entries = []
        for name, count in robots.items():
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
                raise TeamError(
                    f"robots[{name!r}] = {count!r}: a count of robots must be an integer >= 1"
                )
            entries.append(f"{name}{COUNT_SEPARATOR}{int(count)}")
        return _nonempty(ENTRY_SEPARATOR.join(entries), robots)
    return _nonempty(ENTRY_SEPARATOR.join(str(r) for r in robots), robots)


def _nonempty(spec: str, robots) -> str:
    if not spec:
        raise TeamError(f"robots = {robots!r} names no robot: give at least one")
    return spec


def team_members(spec: str) -> list[str]:
    """The robot entry of every agent, in agent order (``disc:2,square`` -> 3 entries)."""
    members: list[str] = []
    for entry in str(spec).split(ENTRY_SEPARATOR):
        entry = entry.strip()
        name, sep, count = entry.rpartition(COUNT_SEPARATOR)
        if not sep:
            name, count = entry, "1"
        if not name or not count.isdigit() or int(count) < 1:
            raise TeamError(
                f"team {spec!r}: entry {entry!r} is not NAME_OR_PATH or NAME_OR_PATH:COUNT "
                "(COUNT an integer >= 1); write e.g. disc:2,diffdrive:2"
            )
        members.extend([name] * int(count))
    return members


def is_team(spec: str) -> bool:
    """Whether ``spec`` is written as a team (entries or counts), not one robot's name."""
    return ENTRY_SEPARATOR in str(spec) or COUNT_SEPARATOR in Path(str(spec)).name


def canonical_team(spec: str) -> tuple[str, int]:
    """``spec`` rewritten with runs of one entry counted, and its agent count: a team of
    one kind (every entry the same file) becomes that entry, the plain one-robot form."""
    members = team_members(spec)
    files = [resolve_robot_path(m) for m in members]
    if len(set(files)) == 1:
        return members[0], len(members)
    runs: list[list] = []
    for member, path in zip(members, files, strict=True):
        if runs and runs[-1][1] == path:
            runs[-1][2] += 1
        else:
            runs.append([member, path, 1])
    text = ENTRY_SEPARATOR.join(
        name if count == 1 else f"{name}{COUNT_SEPARATOR}{count}" for name, _, count in runs
    )
    return text, len(members)


@dataclass(frozen=True)
class Team:
    """The robots of one team: one model per agent, and the groups of its kinds."""

    members: tuple[RobotModel, ...]
    """The robot of agent k, for every agent."""

    @property
    def n_agents(self) -> int:
        return len(self.members)

    @property
    def kinds(self) -> tuple[RobotModel, ...]:
        """Each robot kind once, in the order it first appears; kinds[0] also builds the
        evader of Pursuit."""
        seen: dict[Path, RobotModel] = {}
        for robot in self.members:
            seen.setdefault(robot.path, robot)
        return tuple(seen.values())

    @property
    def mixed(self) -> bool:
        """More than one kind: the env's arrays are per group."""
        return len(self.kinds) > 1

    @property
    def groups(self) -> dict[str, np.ndarray]:
        """Group name (the kind's model name) -> its agent indices, ascending."""
        return {
            kind.name: np.array(
                [k for k, r in enumerate(self.members) if r.path == kind.path], dtype=np.intp
            )
            for kind in self.kinds
        }

    def kind(self, group: str) -> RobotModel:
        """The robot model of ``group``."""
        return next(k for k in self.kinds if k.name == group)

    @property
    def radii(self) -> np.ndarray:
        """[n_agents] footprint radius of every agent."""
        return np.array([r.radius for r in self.members], dtype=np.float64)

    def describe(self) -> str:
        """``disc x2, diffdrive x2``: the groups and their sizes, for messages."""
        return ", ".join(f"{g} x{len(i)}" for g, i in self.groups.items())


def load_team(spec: str, n_agents: int) -> Team:
    """Load and validate every robot of ``spec`` (each file once) for ``n_agents`` agents:
    a one-robot spec is ``n_agents`` copies; a team spec must count ``n_agents`` exactly."""
    members = team_members(spec) if is_team(spec) else [str(spec)] * n_agents
    if len(members) != n_agents:
        raise TeamError(
            f"team {spec!r} has {len(members)} robots but n_agents = {n_agents}: give "
            f"n_agents = {len(members)}, or change the counts"
        )
    models: dict[Path, RobotModel] = {}
    per_agent = []
    for member in members:
        path = resolve_robot_path(member)
        if path not in models:
            models[path] = load_robot(member)
        per_agent.append(models[path])
    names: dict[str, Path] = {}
    for robot in models.values():
        if names.setdefault(robot.name, robot.path) != robot.path:
            raise TeamError(
                f"team {spec!r}: the robot files {names[robot.name]} and {robot.path} have one "
                f"model name {robot.name!r}, so their groups would share it: rename one file"
            )
    return Team(tuple(per_agent))
