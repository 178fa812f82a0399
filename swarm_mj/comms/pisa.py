"""PISA: a permutation-invariant set autoencoder (Kortvelesy et al.), the communication layer.

Each robot encodes the set of observations it receives into one fixed-size latent. The
module is pure torch and knows nothing of MuJoCo.

Encoder, for a set {x_1..x_n} (n <= max_set_size), all in normalised units:

    r_j   = w . x_j + b                      rank, a scalar per element
    order = stable argsort of r within the set, padding ranked +inf (always last)
    z     = sum_{i<n} key(onehot(i)) * value(x_order[i]) + card(n)

Decoder: size logits = size_head(z) over 0..max_set_size; element i = dec(z * query(onehot(i))).

Two defects of the TAC implementation are fixed: elements are sorted within their own set
only (TAC sorted a whole batch by signed rank plus a batch offset, so neighbouring sets
interleaved), and padding is replaced with zeros by ``torch.where`` before any arithmetic,
so NaN or huge padding values can never leak into a latent.

The rank layer is a fixed random projection (frozen at initialisation, like upstream PISA
where the sort leaves it without gradient). A set's latent depends on the rank only through
a permutation, which is piecewise constant, so no gradient describes how the order should
change; a straight-through weighting would only let the optimiser rotate the projection and
reshuffle the decoder's positional targets mid-training. ``rank_grad=True`` enables such a
straight-through path (forward unchanged: ``value * (1 + r - r.detach())``) for
experiments; measured here it brings no gain, so it is off by default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from swarm_mj.errors import UserError, WriteError

CHECKPOINT_FORMAT = "swarm_mj.pisa/1"
"""Tag stored in every checkpoint; bump it when the file layout changes."""

_MIN_STD = 1e-6
"""Fields with a smaller standard deviation (constants, e.g. Discovery's zero task slot) are
normalised with std 1 so they stay finite and keep raw units."""


class CodecError(UserError):
    """A codec used with inputs, settings or a file it cannot take."""


class NonFiniteInputError(CodecError):
    """A present set element holds NaN or inf: no latent or error of it means anything."""


class CodecNotFoundError(CodecError, FileNotFoundError):
    """No codec file at the given path."""


def _mlp(in_dim: int, out_dim: int, hidden: int | None = None) -> nn.Sequential:
    """PISA's MLP: one hidden layer of width (in+out)//2, LayerNorm, Mish."""
    hidden = hidden or max((in_dim + out_dim) // 2, 1)
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.LayerNorm(hidden), nn.Mish(), nn.Linear(hidden, out_dim)
    )


class SetAutoencoder(nn.Module):
    """Encode a variable-size set of observations into a fixed-size latent, and back.

    Callers pass raw observations; normalisation (``fit_normalisation``) lives inside as
    buffers. ``seed`` makes the initial weights reproducible without touching global RNG.
    """

    # the buffers registered in __init__, typed for the checker (nn.Module's __getattr__
    # would make each a Tensor | Module)
    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    error_stats: torch.Tensor
    latent_mean: torch.Tensor
    latent_std: torch.Tensor
    onehots: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        latent_dim: int = 72,
        max_set_size: int = 32,
        hidden: int | None = None,
        size_weight: float = 1.0,
        ood_sigmas: float = 3.0,
        rank_grad: bool = False,
        seed: int = 0,
    ):
        super().__init__()
        if obs_dim < 1 or latent_dim < 1 or max_set_size < 1:
            raise CodecError(
                f"obs_dim, latent_dim and max_set_size must be >= 1, got {obs_dim}, "
                f"{latent_dim}, {max_set_size}"
            )
        self.config = {
            "obs_dim": int(obs_dim),
            "latent_dim": int(latent_dim),
            "max_set_size": int(max_set_size),
            "hidden": None if hidden is None else int(hidden),
            "size_weight": float(size_weight),
            "ood_sigmas": float(ood_sigmas),
            "rank_grad": bool(rank_grad),
            "seed": int(seed),
        }
        self.obs_dim, self.latent_dim, self.max_set_size = obs_dim, latent_dim, max_set_size
        self.size_weight, self.ood_sigmas, self.rank_grad = size_weight, ood_sigmas, rank_grad
        self.metadata: dict[str, Any] = {}

        # Build under a forked global RNG so construction leaves global state untouched, then
        # re-initialise every parameter from our own generator.
        with torch.random.fork_rng(devices=[]):
            self.rank = nn.Linear(obs_dim, 1)
            self.enc_key = _mlp(max_set_size, latent_dim, hidden)
            self.enc_value = _mlp(obs_dim, latent_dim, hidden)
            self.cardinality = nn.Linear(1, latent_dim)
            self.size_head = _mlp(latent_dim, max_set_size + 1, hidden)
            self.dec_query = _mlp(max_set_size, latent_dim, hidden)
            self.dec_element = _mlp(latent_dim, obs_dim, hidden)
        self._init_parameters(torch.Generator().manual_seed(int(seed)))
        if not rank_grad:
            self.rank.requires_grad_(False)

        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.register_buffer("error_stats", torch.full((2,), float("nan")))
        # Latent standardisation for the policy (identity until fit_latent_normalisation): the
        # raw latent's scale is whatever pre-training left, about 10x the observations'.
        self.register_buffer("latent_mean", torch.zeros(latent_dim))
        self.register_buffer("latent_std", torch.ones(latent_dim))
        self.register_buffer("onehots", torch.eye(max_set_size), persistent=False)

    def _init_parameters(self, generator: torch.Generator) -> None:
        """Same scheme as torch's nn.Linear default, drawn from an explicit generator."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.kaiming_uniform_(module.weight, a=math.sqrt(5), generator=generator)
                bound = 1.0 / math.sqrt(module.in_features)
                nn.init.uniform_(module.bias, -bound, bound, generator=generator)

    # ----------------------------------------------------------------- normalisation
    @torch.no_grad()
    def fit_normalisation(self, samples: torch.Tensor) -> None:
        """Set the per-dimension mean/std from raw observations ``[M, obs_dim]``."""
        samples = torch.as_tensor(samples, dtype=torch.float32).reshape(-1, self.obs_dim)
        if samples.shape[0] < 2 or not torch.isfinite(samples).all():
            raise CodecError("fit_normalisation needs >= 2 finite samples of shape [M, obs_dim]")
        std = samples.std(dim=0)
        self.obs_mean.copy_(samples.mean(dim=0))
        self.obs_std.copy_(torch.where(std < _MIN_STD, torch.ones_like(std), std))

    @torch.no_grad()
    def fit_latent_normalisation(self, x: torch.Tensor, mask: torch.Tensor) -> None:
        """Set the per-dimension latent mean/std from sets ``x``, ``mask`` (>= 2 of them)."""
        z = self.encode(x, mask)
        if z.shape[0] < 2 or not torch.isfinite(z).all():
            raise CodecError("fit_latent_normalisation needs >= 2 sets with finite latents")
        std = z.std(dim=0)
        self.latent_mean.copy_(z.mean(dim=0))
        self.latent_std.copy_(torch.where(std < _MIN_STD, torch.ones_like(std), std))

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.obs_mean) / self.obs_std

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.obs_std + self.obs_mean

    # ----------------------------------------------------------------------- encoder
    def _check_inputs(
        self, x: torch.Tensor, mask: torch.Tensor, finite: bool = True
    ) -> tuple[torch.Tensor, ...]:
        """Shapes, and (``finite``) no NaN or inf in a present element; padding may hold
        anything."""
        x = torch.as_tensor(x, dtype=torch.float32)
        mask = torch.as_tensor(mask, dtype=torch.bool)
        if x.ndim != 3 or x.shape[-1] != self.obs_dim or mask.shape != x.shape[:2]:
            raise CodecError(
                f"expected x [B, N, {self.obs_dim}] and mask [B, N], got x {tuple(x.shape)} "
                f"and mask {tuple(mask.shape)}"
            )
        if x.shape[1] > self.max_set_size:
            raise CodecError(
                f"sets have up to {x.shape[1]} slots but this codec holds max_set_size="
                f"{self.max_set_size}; pre-train with a larger --max-set-size"
            )
        if finite:
            bad = _nonfinite_sets(x, mask)
            if bad.any():
                sets = torch.nonzero(bad).flatten()[:5].tolist()
                raise NonFiniteInputError(
                    f"{int(bad.sum())} set(s) (e.g. {sets}) have NaN or inf in a present "
                    "element: the codec encodes finite observations only; check the env's "
                    "observations, or ask is_ood, which flags such sets"
                )
        return x, mask

    def _sorted_normalised(self, x: torch.Tensor, mask: torch.Tensor):
        """Normalise, rank and sort each set; returns (x_sorted, mask_sorted, rank_sorted).

        Padding is replaced by the mean (normalised: exactly 0) *before* any arithmetic
        (``where``, not multiplication, so NaN padding cannot propagate) and ranked +inf so
        it sorts to the end. The rank is an elementwise product-and-sum so an element's rank
        is bit-identical whatever batch or position it sits in, keeping near-ties stable.
        """
        xn = self.normalise(torch.where(mask.unsqueeze(-1), x, self.obs_mean))
        rank = (xn * self.rank.weight[0]).sum(-1) + self.rank.bias[0]
        order = torch.argsort(torch.where(mask, rank.detach(), math.inf), dim=1, stable=True)
        xs = torch.gather(xn, 1, order.unsqueeze(-1).expand_as(xn))
        ms = torch.gather(mask, 1, order)
        rs = torch.gather(rank, 1, order)
        return xs, ms, rs

    def _encode_sorted(self, xs, ms, rs) -> torch.Tensor:
        n_slots = xs.shape[1]
        keys = self.enc_key(self.onehots[:n_slots])  # [N, L]: position i -> key MLP(onehot(i))
        values = self.enc_value(xs)  # [B, N, L]
        if self.rank_grad:
            values = values * (1.0 + rs - rs.detach()).unsqueeze(-1)
        terms = torch.where(ms.unsqueeze(-1), keys * values, 0.0)
        n = ms.sum(dim=1, keepdim=True).to(xs.dtype)
        return terms.sum(dim=1) + self.cardinality(n)

    def encode(
        self, x: torch.Tensor, mask: torch.Tensor, standardise: bool = False
    ) -> torch.Tensor:
        """Latents ``[B, latent_dim]`` of sets ``x [B, N, obs_dim]`` (raw units), ``mask [B, N]``
        True where an element is present. N may be below max_set_size; padding is ignored.

        ``standardise`` maps each latent dimension to zero mean and unit std over the
        pre-training sets (``fit_latent_normalisation``), the scale a policy network expects;
        the decoder takes the raw latent.
        """
        x, mask = self._check_inputs(x, mask)
        z = self._encode_sorted(*self._sorted_normalised(x, mask))
        return (z - self.latent_mean) / self.latent_std if standardise else z

    forward = encode

    # ----------------------------------------------------------------------- decoder
    def _decode_normalised(self, z: torch.Tensor, n_slots: int):
        queries = self.dec_query(self.onehots[:n_slots])  # [n_slots, L]
        elements = self.dec_element(z.unsqueeze(1) * queries)  # [B, n_slots, D]
        return elements, self.size_head(z)

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_hat [B, max_set_size, obs_dim] raw units in rank order, size [B] long)``.

        Rows at or beyond the predicted size are the decoder's output for unused positions
        and carry no meaning.
        """
        elements, size_logits = self._decode_normalised(z, self.max_set_size)
        return self.denormalise(elements), size_logits.argmax(dim=-1)

    # -------------------------------------------------------------------------- loss
    def reconstruction_parts(self, x: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-set parts of the error, each ``[B]``; see ``reconstruction_error``."""
        x, mask = self._check_inputs(x, mask)
        xs, ms, rs = self._sorted_normalised(x, mask)
        z = self._encode_sorted(xs, ms, rs)
        elements, size_logits = self._decode_normalised(z, xs.shape[1])
        n = ms.sum(dim=1)
        sq = torch.where(ms.unsqueeze(-1), (elements - xs) ** 2, 0.0).sum(dim=(1, 2))
        mse = sq / (n.clamp(min=1) * self.obs_dim).to(sq.dtype)
        size_ce = F.cross_entropy(size_logits, n, reduction="none")
        return {
            "error": mse + self.size_weight * size_ce,
            "mse": mse,
            "size_ce": size_ce,
            "size_correct": size_logits.argmax(dim=-1) == n,
            "x_hat_sorted": elements,
            "x_sorted": xs,
            "mask_sorted": ms,
        }

    def reconstruction_error(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Per-set error ``[B]``, the training loss and the OOD score.

        error = mean over present elements i and dims d of (dec_i,d - x_(i),d)^2, in
        normalised units, where x_(i) is the input element of rank i (positional matching
        in sort order, no Hungarian matching) + size_weight * cross-entropy of the size
        logits against the true set size n. An empty set contributes only the size term.
        """
        return self.reconstruction_parts(x, mask)["error"]

    def loss(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean error over the batch (differentiable) and its parts as floats for logging."""
        parts = self.reconstruction_parts(x, mask)
        loss = parts["error"].mean()
        return loss, {
            "loss": float(loss.detach()),
            "mse": float(parts["mse"].detach().mean()),
            "size_ce": float(parts["size_ce"].detach().mean()),
            "size_acc": float(parts["size_correct"].float().mean()),
        }

    # --------------------------------------------------------------------------- OOD
    @torch.no_grad()
    def calibrate(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[float, float]:
        """Store mean and std of the per-set error on held-out pre-training sets.

        The threshold only judges data from the source it was calibrated on: a codec
        calibrated on uniform samples flags rollout sets that sit at the edge of the uniform
        support, so calibrate on the source you will detect on.
        """
        error = self.reconstruction_error(x, mask)
        if error.numel() < 2 or not torch.isfinite(error).all():
            raise CodecError("calibrate needs >= 2 held-out sets with finite error")
        self.error_stats.copy_(torch.stack([error.mean(), error.std()]))
        return float(self.error_stats[0]), float(self.error_stats[1])

    @property
    def ood_threshold(self) -> float | None:
        """mean + ood_sigmas * std of the held-out pre-training error; None if uncalibrated."""
        if torch.isnan(self.error_stats).any():
            return None
        return float(self.error_stats[0] + self.ood_sigmas * self.error_stats[1])

    @torch.no_grad()
    def is_ood(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the set's reconstruction error exceeds ``ood_threshold``, or is not a
        number. A set with NaN or inf in a present element is out of distribution by
        definition: it is flagged (never False), where ``encode`` refuses it."""
        threshold = self.ood_threshold
        if threshold is None:
            raise RuntimeError(
                "this SetAutoencoder has no OOD threshold: call calibrate(x, mask) on held-out "
                "pre-training sets (swarm-mj pretrain does this) before is_ood"
            )
        x, mask = self._check_inputs(x, mask, finite=False)
        bad = _nonfinite_sets(x, mask)
        x = torch.where(bad[:, None, None], 0.0, x)  # scored as zeros, then flagged anyway
        error = self.reconstruction_error(x, mask)
        return ~(error <= threshold) | bad

    # ---------------------------------------------------------------------- checking
    def check_obs_dim(self, obs_dim: int, obs_fields: Mapping[str, Any] | None = None) -> None:
        """Raise if this codec cannot read an env's observations (size, or field layout when
        both sides know it)."""
        source = self.metadata.get("path", "this codec")
        if int(obs_dim) != self.obs_dim:
            raise CodecError(
                f"{source} was pre-trained on {self.obs_dim}-dim observations but the env gives "
                f"{obs_dim}; pre-train a codec for this task and robot (swarm-mj pretrain)"
            )
        stored = self.metadata.get("obs_fields")
        if obs_fields is not None and stored is not None:
            given = _fields_to_json(obs_fields)
            if given != stored:
                raise CodecError(
                    f"{source} was pre-trained on the observation layout {stored} but the env "
                    f"has {given}; pre-train a codec for this task and robot"
                )

    # ----------------------------------------------------------------- serialisation
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """A state saved before latent standardisation existed (no ``latent_mean`` or
        ``latent_std``) loads with the identity standardisation, also as a submodule."""
        for name in ("latent_mean", "latent_std"):
            state_dict.setdefault(prefix + name, getattr(self, name).clone())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def save(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write weights, config, normalisation, error stats and metadata to one file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {**self.metadata, **(metadata or {})}
        meta.pop("path", None)
        if meta.get("obs_fields") is not None:
            meta["obs_fields"] = _fields_to_json(meta["obs_fields"])
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": dict(self.config),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "metadata": meta,
        }
        tmp = path.with_name(path.name + ".tmp")
        try:  # never leave a half-written checkpoint under the real name, nor its .tmp
            with open(tmp, "wb") as f:  # a Python file: a full disk is an OSError
                torch.save(payload, f)
            tmp.replace(path)
        except BaseException as exc:
            tmp.unlink(missing_ok=True)
            if isinstance(exc, OSError):
                raise WriteError(exc, path) from exc
            raise
        self.metadata = meta
        return path

    @classmethod
    def load(cls, path: str | Path) -> SetAutoencoder:
        """Read a checkpoint written by ``save``; one clear error if missing or unreadable."""
        path = Path(path)
        fix = "re-run `swarm-mj pretrain --out PATH` to write a fresh codec"
        if not path.is_file():
            raise CodecNotFoundError(f"no PISA checkpoint at {path}; {fix}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
            if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
                raise CodecError(f"not a {CHECKPOINT_FORMAT} checkpoint")
            model = cls(**payload["config"])
            model.load_state_dict(payload["state_dict"])
        except Exception as exc:
            raise CodecError(
                f"{path} is not a readable PISA checkpoint ({_reason(exc)}); {fix}"
            ) from exc
        model.metadata = {**payload.get("metadata", {}), "path": str(path)}
        return model


def _reason(exc: Exception) -> str:
    """A short reason a file would not load: torch's own advice to load untrusted files
    with ``weights_only=False`` is not passed on."""
    text = str(exc).strip()
    if "weights only load failed" in text.lower():
        return "torch reads it as no file of plain tensors written by torch.save"
    first = text.splitlines()[0][:200] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def _nonfinite_sets(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``[B]`` bool: some present element of the set holds NaN or inf."""
    return (mask & ~torch.isfinite(x).all(dim=-1)).any(dim=1)


def _fields_to_json(fields: Mapping[str, Any]) -> dict[str, list[int]]:
    """Field layout as ``name -> [start, stop]`` (slices are not stored in checkpoints)."""
    out = {}
    for name, field in fields.items():
        if isinstance(field, slice):
            out[str(name)] = [int(field.start or 0), int(field.stop)]
        else:
            start, stop = field
            out[str(name)] = [int(start), int(stop)]
    return out
