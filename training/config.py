"""The one typed configuration of an IPPO run, its presets, and its command-line flags.

Every field below is a flag of ``swarm-mj train`` (``num_envs`` -> ``--num-envs``); the
string under each field is its ``--help`` text (``swarm_mj.flags``, shared by every
command), so the help and the code cannot drift apart. ``--preset paper`` is the paper's
VMAS table (facts.md section 5); ``--preset decisive`` is what the pre-registered suite ran
with (the defaults until the time-to-result change); the default is what reaches a learnt
Discovery policy soonest in wall-clock time on 2 cores (``python -m training.bench_train
--time-to-return``; width 64, minibatch 6400, lr 2e-3, one torch thread). Why each
default differs from the paper is written next to the field and collected in ``PAPER``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

from swarm_mj import flags
from swarm_mj.env import BACKENDS
from swarm_mj.errors import ConfigError

COMMS = ("none", "agnostic", "specific")
DEVICE = re.compile(r"cuda(:\d+)?")
"""A Warp GPU device name (``cpu`` is the other); whether it exists is checked when the env
is built."""
PRECISIONS = ("fp32", "bf16")
LR_SCHEDULES = ("constant", "linear")
FIELDS_ADDED: dict[str, Any] = {"backend": "c", "device": "cpu", "lr_schedule": "constant"}
"""TrainConfig fields newer than some saved runs, with the value every run before them
had: a saved config without one ran with that value, whatever today's default is (a
resume keeps it, a checkpoint that lacks it is compared as having it)."""
AUTO = "auto"


def bf16_is_fast() -> bool:
    """True if this CPU has bfloat16 matrix units (AMX or AVX512-BF16), which oneDNN uses for
    bf16 matmuls; elsewhere bf16 autocast is emulated and several times slower than fp32."""
    import torch

    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def fastest_precision(device: str = "cpu") -> str:
    """bf16 where the update's device runs it natively: a CPU with bf16 units, a GPU that
    supports bf16 (Ampere and later); else fp32."""
    if device.startswith("cuda"):
        import torch

        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if bf16_is_fast() else "fp32"


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines an IPPO run; saved to ``config.json`` in the run folder."""

    # ------------------------------------------------------------------ task and env
    task: str = "discovery"
    """Task name from the swarm_mj task registry (discovery, flocking, pursuit)."""
    n_agents: int = 4
    """Robots per world; the policy is shared, so any count works with agent_id off."""
    robot: str = "disc"
    """Robot model name or MJCF path, passed to swarm_mj.make_env."""
    discrete_actions: bool = False
    """Use the 5-way discrete action set (no-op, -x, +x, -y, +y) instead of a 2-D force."""
    max_steps: int = 200
    """Episode length; episodes end by time-limit truncation, bootstrapped with the value."""
    backend: str = "c"
    """Physics engine of the env: c (MuJoCo's C engine, mujoco.batch) or warp (MuJoCo Warp,
    float32; the warp extra, docs/warp.md). On warp the rollout steps the env's DeviceEnv:
    observations, rewards and resets on the Warp device, read as torch tensors (a task
    without device terms, a plugin's, through host arrays)."""
    device: str = "cpu"
    """Warp device of --backend warp: cpu (Warp's CPU device), or cuda / cuda:N, where the
    env, the policy, its rollout storage and the PPO update all run on that GPU (the policy
    stays on the CPU when the rollout goes through host arrays). The c backend runs on the
    cpu only."""
    num_envs: int = 64
    """Worlds simulated in parallel. Paper: 300 (60000 frames / 200 steps), see PAPER."""
    rollout_steps: int = 200
    """Control steps per world per iteration. Each iteration starts from a fresh reset seeded
    from (seed, iteration), so iterations never depend on env carry-over and --resume is exact;
    keep it a multiple of max_steps to train on whole episodes."""
    steps: int = 2_000_000
    """Env-step budget (worlds x control steps, not agent steps): the run does as many whole
    iterations as fit in it, at least one."""
    seed: int = 0
    """Seeds the networks, action sampling, minibatch order and the per-iteration resets."""
    threads: int = 1
    """torch intra-op threads; the physics (mujoco.batch) uses every core either way. One, not
    two: the networks are small, and torch's second OpenMP thread spins on the core the
    physics threads need (on 2 cores of an AMD EPYC a rollout beside other work took 8x
    longer with two torch threads; alone, one thread gave the faster iteration). The suite
    ran with 2 (``--preset decisive``)."""

    # ------------------------------------------------------------------ communication
    comms: str = "none"
    """none: zeros latent (no-comms baseline); agnostic: frozen pre-trained codec from
    --codec; specific: without --codec, a fresh encoder trained end to end by the PPO loss
    and saved as RUN/codec.pt; with --codec, such a task-specific codec loaded frozen."""
    codec: str | None = None
    """Path of a SetAutoencoder file (swarm-mj pretrain output, or RUN/codec.pt)."""
    latent_dim: int = 72
    """Latent size for --comms none (the zeros) and a fresh specific encoder; a loaded codec
    brings its own."""
    max_set_size: int = 32
    """Largest set a fresh specific encoder can read (its one-hot position size)."""
    comm_range: float | None = None
    """Communication radius in metres; none = full connectivity, as in the paper."""
    comm_dropout: float = 0.0
    """Probability that a neighbour's message is lost at a step (own obs always kept)."""
    standardise_latent: bool = True
    """Feed the policy a pre-trained codec's latent standardised with the codec's own
    pre-training statistics (zero mean, unit std per dimension); false feeds it raw."""
    codec_metrics_every: int = 10
    """Rollout stride at which the agnostic codec's reconstruction error and OOD rate are
    measured (decoding every step would cost as much as the policy)."""

    # ------------------------------------------------------------------ networks
    width: int = 64
    """Hidden width of the policy and value MLPs. Paper: 256 for Discovery (the suite's); 64
    reached the same training return in fewer env steps at about a third of the update's
    cost (``python -m training.bench_train --time-to-return``, results/speed/)."""
    depth: int = 2
    """Hidden Tanh layers of each MLP (TAC: 2)."""
    agent_id: bool = False
    """Append a one-hot agent id to the policy input; off so a policy trained with 4 agents
    runs with 5 or 10."""
    init_log_std: float = 0.0
    """Initial log std of the Gaussian (state-independent, learnt); actions are sampled then
    clipped to the action space, log-probs are of the unclipped sample."""
    precision: str = AUTO
    """Precision of the PPO update's network passes. bf16: the policy and value MLPs under
    CPU autocast (bfloat16 matmuls on the CPU's matrix units; float32 weights, gradients,
    Adam and loss), about 1.4x faster updates on a CPU with AMX; it learnt as well as fp32
    in the learning check (``python -m training.experiments precision``, results/learning/).
    On a CPU without bf16 units (AVX2 only) bf16 is 8-10x slower than fp32. auto: bf16 where
    the CPU has those units (with --device cuda: where the GPU supports bf16), else fp32,
    decided when the config is built, so the saved config names what ran. Acting (rollouts,
    evaluation) and the codec run in fp32."""

    # ------------------------------------------------------------------ PPO
    lr: float = 2e-3
    """Adam step size. Paper: 5e-5, which had not left the random policy's return after
    0.64M Discovery steps here (see PAPER); the suite's 1e-3 (``--preset decisive``) at
    width 256 and minibatch 1600. At width 64 and minibatch 6400, 2e-3 reached the
    threshold return in 0.32x (no comms) and 0.37x (frozen agnostic codec) of the suite's
    wall time, where 4e-3, the first default of this width, took 0.45x and 0.77x
    (``d-lr2e-3`` in results/speed/, docs/speed.md); with ``ent_coeff`` 0.01 since."""
    lr_schedule: str = "constant"
    """constant: ``lr`` throughout. linear: from ``lr`` at the first iteration down by
    equal steps towards 0 at ``steps`` (CleanRL's ``anneal_lr``: iteration k of n updates at
    lr x (1 - k / n)), a function of the iteration alone, so a resume continues it; a resume
    that changes ``steps`` changes the rest of the schedule."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL's value; RLlib's torch default is 1e-8)."""
    gamma: float = 0.99
    """Discount factor (paper)."""
    gae_lambda: float = 0.9
    """GAE lambda (paper)."""
    clip: float = 0.2
    """PPO ratio clip (paper)."""
    kl_coeff: float = 0.01
    """Initial coefficient of the KL penalty (paper); adapted RLlib-style every iteration."""
    kl_target: float = 0.01
    """KL target: coeff x1.5 if KL > 2 target, x0.5 if KL < target / 2 (paper)."""
    vf_coeff: float = 1.0
    """Value loss coefficient (paper); the value loss is the unclipped squared error."""
    ent_coeff: float = 0.01
    """Entropy bonus coefficient. Paper: 0 (``--preset decisive`` and ``paper``). Without
    it the Gaussian's learnt log std fell throughout and, over a run longer than the
    threshold's, the return fell with it (lr 2e-3: a final 2.47 after 7.4M env steps on
    seed 0); 0.01 held the spread up, reached the threshold return in 0.38x (no comms) and
    0.41x (agnostic) of the suite's wall time, and passed the quality check
    (``d-ent0.01`` in results/speed/, docs/speed.md)."""
    num_epochs: int = 4
    """Passes over each iteration's batch. Paper (TAC): 40, ten times the update compute
    per sample, see PAPER."""
    minibatch_size: int = 6400
    """Agent samples per gradient step (8 per epoch of the default 51,200). Paper: 4096 out
    of 240k; the suite's 1600 (32 per epoch). At width 64 the update's cost is that of its
    steps, not of its samples: 6400 with lr 4e-3 reached the threshold return in about as
    many env steps as 1600 with lr 2e-3, at half the update time, and 6400 with 2e-3 in
    fewer still (results/speed/)."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this; 0 disables it (RLlib's default, the paper's
    preset)."""
    norm_adv: bool = True
    """Standardise advantages over the whole batch before the update (RLlib does)."""

    # ------------------------------------------------------------------ bookkeeping
    checkpoint_every: int = 10
    """Write RUN/checkpoint.pt every this many iterations (and always at the end)."""
    eval_every: int = 10
    """Run the deterministic evaluation every this many iterations (and at the end); 0 = off."""
    eval_episodes: int = 20
    """Evaluation episodes, one per world, on fixed seeds."""
    eval_seed: int = 12345
    """Seed of the evaluation worlds; fixed across training seeds so runs face the same
    episodes."""

    def __post_init__(self) -> None:
        if self.precision == AUTO:  # fixed for the run's life: a resume keeps the saved one
            object.__setattr__(self, "precision", fastest_precision(str(self.device)))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            kind = flags.base_type(f.type)
            if value is None and flags.is_optional(f.type):
                continue
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))
            elif not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                raise ConfigError(f"{f.name} must be {kind.__name__}, got {value!r}")
        checks = [
            (self.comms in COMMS, f"comms must be one of {', '.join(COMMS)}, got {self.comms!r}"),
            (
                self.backend in BACKENDS,
                f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}",
            ),
            (
                self.device == "cpu" or DEVICE.fullmatch(self.device) is not None,
                f"device must be cpu, cuda or cuda:N, got {self.device!r}",
            ),
            (
                self.backend == "warp" or self.device == "cpu",
                f"--device {self.device} needs --backend warp (the c backend runs on the cpu)",
            ),
            (
                self.precision in PRECISIONS,
                f"precision must be fp32, bf16 or auto, got {self.precision!r}",
            ),
            (
                self.lr_schedule in LR_SCHEDULES,
                f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}",
            ),
            (
                self.comms != "agnostic" or self.codec is not None,
                "--comms agnostic needs --codec PATH (a codec written by swarm-mj pretrain)",
            ),
            (
                self.comms != "none" or self.codec is None,
                "--codec is only used with --comms agnostic or specific; drop it or pick a comms",
            ),
        ]
        positive = [
            "n_agents",
            "max_steps",
            "num_envs",
            "rollout_steps",
            "steps",
            "threads",
            "latent_dim",
            "max_set_size",
            "codec_metrics_every",
            "width",
            "depth",
            "num_epochs",
            "minibatch_size",
            "eval_episodes",
        ]
        checks += [(getattr(self, name) > 0, f"{name} must be > 0") for name in positive]
        checks += [
            (math.isfinite(getattr(self, f.name)), f"{f.name} must be a finite number")
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), float)
        ]
        checks += [
            (self.seed >= 0, f"seed must be >= 0, got {self.seed}"),
            (self.eval_seed >= 0, f"eval_seed must be >= 0, got {self.eval_seed}"),
        ]
        checks += [
            (self.lr > 0 and math.isfinite(self.lr), "lr must be a positive number"),
            (0 <= self.gamma <= 1, "gamma must be in [0, 1]"),
            (0 <= self.gae_lambda <= 1, "gae_lambda must be in [0, 1]"),
            (self.clip > 0, "clip must be > 0"),
            (self.kl_coeff >= 0 and self.kl_target > 0, "kl_coeff >= 0 and kl_target > 0"),
            (self.vf_coeff >= 0 and self.ent_coeff >= 0, "vf_coeff and ent_coeff must be >= 0"),
            (self.max_grad_norm >= 0, "max_grad_norm must be >= 0 (0 disables clipping)"),
            (self.adam_eps > 0, "adam_eps must be > 0"),
            (0 <= self.comm_dropout < 1, "comm_dropout must be in [0, 1)"),
            (self.comm_range is None or self.comm_range > 0, "comm_range must be > 0 or none"),
            (
                self.checkpoint_every >= 0 and self.eval_every >= 0,
                "checkpoint_every and eval_every must be >= 0",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)

    # ------------------------------------------------------------------ derived
    @property
    def batch_env_steps(self) -> int:
        """Env steps collected per iteration."""
        return self.num_envs * self.rollout_steps

    @property
    def num_iterations(self) -> int:
        """Whole iterations that fit in ``steps`` (at least one): the budget is never
        exceeded, so 2M steps at 12800 per iteration is 156 iterations (1,996,800 steps)."""
        return max(1, self.steps // self.batch_env_steps)

    def lr_at(self, iteration: int) -> float:
        """The Adam step size of 0-based ``iteration`` (``lr_schedule``)."""
        if self.lr_schedule == "linear":
            return self.lr * (1.0 - iteration / self.num_iterations)
        return self.lr

    @property
    def trains_codec(self) -> bool:
        """True when this run trains a fresh task-specific encoder through the PPO loss."""
        return self.comms == "specific" and self.codec is None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, values: dict[str, Any], preset: str = "default") -> TrainConfig:
        """Build from a preset plus overrides; unknown keys raise instead of being ignored."""
        if preset not in PRESETS:
            raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"unknown config keys: {', '.join(unknown)}")
        return cls(**{**PRESETS[preset], **values})

    @classmethod
    def from_saved(cls, values: dict[str, Any]) -> TrainConfig:
        """A run's saved config (its config.json or checkpoint): a field it predates takes
        the value runs had before the field existed (``FIELDS_ADDED``), not today's default."""
        return cls.from_dict({**FIELDS_ADDED, **values})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PAPER: dict[str, Any] = {
    "lr": 5e-5,
    "adam_eps": 1e-8,
    "num_envs": 300,  # 60000 frames per iteration = 300 worlds x 200 steps
    "rollout_steps": 200,
    "num_epochs": 40,
    "minibatch_size": 4096,
    "max_grad_norm": 0.0,
    "steps": 12_000_000,
}
"""The paper's VMAS table (TAC, RLlib) where it differs from the suite's settings (DECISIVE,
the defaults when these measurements were made; today's default then moved to width 64,
minibatch 6400, lr 2e-3 and one torch thread for time to result). Shared: gamma 0.99,
lambda 0.9, clip 0.2, KL 0.01/0.01, vf 1, entropy 0, width 256 x 2 Tanh.

Why the suite's settings differ:
- lr 1e-3, not 5e-5. Measured on Discovery, --comms none, this preset otherwise: 5e-5 was
  still at the random policy's level at 0.64M steps (eval return 0.8; 3e-4: 7.75); the
  paper's 12M-step budget hides that, 2M does not. After 2M steps, on 100 unseen episodes,
  1e-3 gave 7.9 / 8.7 / 7.8 (seeds 0-2) against 6.2 / 6.4 / 6.7 with 3e-4, which peaked
  near 1M steps and then slipped back (random policy: 0.25).
- 64 x 200 = 12800 frames and 4 epochs, not 60000 and 40: the paper's batch gives only 33
  rollout-update cycles in 2M steps (ours: 156), and its 40 passes cost ~75 s per iteration
  on 2 cores (``python -m training.bench_train``: ~4 h of updates for its 12M steps); 4
  passes spend a tenth of that compute per sample and learn Discovery inside 2M steps.
- minibatch 1600 keeps 32 gradient steps per epoch at the smaller batch.
- max_grad_norm 0.5 and adam_eps 1e-5 are CleanRL's values (RLlib does not clip by
  default). The global gradient norm measured in our runs has a median near 0.5, so the
  clip bounds about half the steps and works together with the higher lr.

With these values the KL per iteration stays near 0.005, below kl_target / 2, so the
adaptive coefficient halves every iteration and the KL penalty fades out: the clipped
surrogate does the work, and the penalty only re-engages (x1.5 per iteration) once an
update moves the policy by more than 2 x kl_target."""

DECISIVE: dict[str, Any] = {
    "threads": 2,
    "num_envs": 64,
    "rollout_steps": 200,
    "max_steps": 200,
    "backend": "c",
    "device": "cpu",
    "steps": 2_000_000,
    "latent_dim": 72,
    "max_set_size": 32,
    "codec_metrics_every": 10,
    "standardise_latent": True,
    "width": 256,
    "depth": 2,
    "agent_id": False,
    "init_log_std": 0.0,
    "precision": AUTO,
    "lr": 1e-3,
    "adam_eps": 1e-5,
    "gamma": 0.99,
    "gae_lambda": 0.9,
    "clip": 0.2,
    "kl_coeff": 0.01,
    "kl_target": 0.01,
    "vf_coeff": 1.0,
    "ent_coeff": 0.0,
    "num_epochs": 4,
    "minibatch_size": 1600,
    "max_grad_norm": 0.5,
    "norm_adv": True,
    "checkpoint_every": 10,
    "eval_every": 10,
    "eval_episodes": 20,
    "eval_seed": 12345,
}
"""The settings the pre-registered suite ran with (the defaults of commit 0ac2d38), every
one written out so that a later change of the defaults cannot reach the suite: the
experiments (``training.experiments``) build every run from this preset, and
``--preset decisive`` gives it to ``swarm-mj train``."""

PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "decisive": DECISIVE,
    # the paper's table where it differs, over the settings its differences were measured
    # against (the suite's)
    "paper": {**DECISIVE, **PAPER},
}


# ---------------------------------------------------------------------- command line
def field_docs() -> dict[str, str]:
    """Field name -> the docstring written under it in this file."""
    return flags.field_docs(TrainConfig)


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per TrainConfig field (``swarm_mj.flags``); absent flags stay absent so a
    caller can tell "given" from "default" (needed by --preset and --resume)."""
    flags.add_config_flags(
        parser,
        TrainConfig,
        title="config (TrainConfig fields)",
        choices={
            "comms": COMMS,
            "precision": (*PRECISIONS, AUTO),
            "backend": BACKENDS,
            "lr_schedule": LR_SCHEDULES,
        },
        metavars={"codec": "PATH", "device": "{cpu,cuda,cuda:N}"},
    )


def config_overrides(namespace: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields given on the command line."""
    return flags.given_fields(namespace, TrainConfig)
