"""Where a run's metric rows go: ``metrics.jsonl`` and ``eval.jsonl`` first, then sinks.

The JSON lines files are the source of truth (``RunLog.write`` appends to them before any
sink sees the row); a sink mirrors each row somewhere a researcher watches a run:
``TensorBoardSink`` writes event files to ``RUN/tensorboard`` (every numeric field a
scalar, under ``train/`` for metrics.jsonl and ``eval/`` for eval.jsonl, at the row's env
step), ``WandbSink`` logs to Weights & Biases (an optional extra; ``WANDB_MODE=offline``
works without an account). A sink is anything with the three methods of ``MetricSink``.

A sink is opened inside the run folder once the trainer holds it, with the rows the JSON
lines files keep: none for a fresh run, those up to the checkpoint for a resumed one (the
rows logged after it are dropped), so that no step is logged twice: the TensorBoard sink
rewrites its event files from them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from swarm_mj.errors import UserError
from training import checkpoint as files

STREAMS = ("metrics", "eval")
"""The row streams of a run: ``RUN/metrics.jsonl`` (one row per iteration) and
``RUN/eval.jsonl`` (one per evaluation)."""
PREFIX = {"metrics": "train", "eval": "eval"}
"""The tag prefix each stream's scalars carry."""


Rows = Mapping[str, Sequence[Mapping[str, Any]]]
"""Rows by stream: ``{"metrics": [...], "eval": [...]}``."""


class MetricSink(Protocol):
    """Receives every row a run logs, after it is in its JSON lines file (as JSON holds it:
    non-finite numbers as None)."""

    def open(self, run: Path, rows: Rows) -> None:
        """The run starts or resumes in ``run``; ``rows`` are those its files keep."""

    def write(self, stream: str, row: Mapping[str, Any]) -> None:
        """One row of ``stream`` ("metrics" or "eval"); its ``step`` is the env step."""

    def close(self) -> None:
        """The run ends (or pauses until --resume)."""


def scalars(row: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, float]]:
    """``(tag, value)`` for every numeric field of ``row``: nested dicts by ``/``, a list
    of numbers by its mean (an evaluation's per-episode returns); None and text skipped."""
    for key, value in row.items():
        tag = f"{prefix}/{key}" if prefix else str(key)
        if isinstance(value, bool):
            yield tag, float(value)
        elif isinstance(value, int | float):
            yield tag, float(value)
        elif isinstance(value, Mapping):
            yield from scalars(value, tag)
        elif isinstance(value, list | tuple) and value:
            numbers = [v for v in value if isinstance(v, int | float) and v is not None]
            if len(numbers) == len(value):
                yield tag, float(sum(numbers) / len(numbers))


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON lines file (a torn line skipped; missing file: none)."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


class RunLog:
    """The run's metric log: each row to its JSON lines file, then to every sink."""

    def __init__(self, run: Path, sinks: Sequence[MetricSink] = ()):
        self.run, self.sinks = run, list(sinks)
        if self.sinks:  # the files hold the rows up to the checkpoint (none for a new run)
            rows = {stream: read_rows(run / f"{stream}.jsonl") for stream in STREAMS}
            for sink in self.sinks:
                sink.open(run, rows)

    def write(self, stream: str, row: Mapping[str, Any]) -> None:
        files.append_jsonl(self.run / f"{stream}.jsonl", dict(row))
        if self.sinks:
            safe = files.json_safe(dict(row))  # what the file holds, so a resume's replay
            for sink in self.sinks:  # gives the sinks the same values
                sink.write(stream, safe)

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()


# ---------------------------------------------------------------------- TensorBoard
class TensorBoardSink:
    """Event files in ``RUN/tensorboard`` (``tensorboard --logdir RUN``), rewritten from the
    JSON lines files when the run opens, so that every step appears once to any reader.
    Needs the ``tensorboard`` package."""

    folder_name = "tensorboard"

    def __init__(self, flush_secs: int = 30):
        self.flush_secs = flush_secs
        self.writer: Any = None

    def open(self, run: Path, rows: Rows) -> None:
        from torch.utils.tensorboard import SummaryWriter

        folder = run / self.folder_name
        for old in folder.glob("events.out.tfevents.*"):  # derived from the files: rebuilt
            old.unlink()
        self.writer = SummaryWriter(str(folder), flush_secs=self.flush_secs)
        for stream, stream_rows in rows.items():
            for row in stream_rows:
                self.write(stream, row)
        self.writer.flush()

    def write(self, stream: str, row: Mapping[str, Any]) -> None:
        step = int(row.get("step", row.get("iteration", 0)))
        prefix = PREFIX.get(stream, stream)
        for tag, value in scalars(row, prefix):
            if tag != f"{prefix}/step" and math.isfinite(value):
                self.writer.add_scalar(tag, value, step)
        if stream == "eval":  # evaluations are rare: show them at once
            self.writer.flush()

    def close(self) -> None:
        self.writer.close()


# ---------------------------------------------------------------------- W&B
class WandbSink:
    """Rows to a Weights & Biases run (``pip install 'swarm-mj[wandb]'``; offline with
    ``WANDB_MODE=offline``, synced later by ``wandb sync``). The run's id is kept in
    ``RUN/wandb-id`` so that a resumed run continues the same W&B run after the rows it has.
    """

    def __init__(self, config: Mapping[str, Any] | None = None, project: str = "swarm-mj"):
        try:
            import wandb
        except ImportError as exc:
            raise UserError("--wandb needs wandb: pip install 'swarm-mj[wandb]'") from exc
        self.wandb, self.config, self.project = wandb, dict(config or {}), project
        self.wandb_run: Any = None
        self.logged: dict[str, int] = {}
        """The last step W&B holds of each stream (a resume skips what it has)."""

    def open(self, run: Path, rows: Rows) -> None:
        # a new run takes the id W&B gives it (wandb.util.generate_id is gone in 0.31);
        # a resumed one asks for the id it kept
        id_file = run / "wandb-id"
        run_id = id_file.read_text().strip() if id_file.is_file() else None
        self.wandb_run = self.wandb.init(
            project=self.project,
            id=run_id,
            resume="allow",
            dir=str(run),
            name=run.name,
            config=self.config,
        )
        if run_id is None:
            id_file.write_text(self.wandb_run.id)
        for stream, stream_rows in rows.items():
            self.logged[stream] = max((int(r.get("step", 0)) for r in stream_rows), default=-1)

    def write(self, stream: str, row: Mapping[str, Any]) -> None:
        step = int(row.get("step", 0))
        if step <= self.logged.get(stream, -1):
            return
        values = {t: v for t, v in scalars(row, PREFIX.get(stream, stream)) if math.isfinite(v)}
        self.wandb_run.log(values, step=step)

    def close(self) -> None:
        self.wandb_run.finish()


def default_sinks(
    *, tensorboard: bool = True, wandb: bool = False, config: Mapping | None = None
) -> list[MetricSink]:
    """The sinks of ``swarm-mj train``: TensorBoard unless turned off (skipped, with a note,
    where the package is missing), W&B when asked for."""
    import sys

    sinks: list[MetricSink] = []
    if tensorboard:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            print(
                "swarm-mj train: no TensorBoard event files (tensorboard is not installed: "
                "pip install 'swarm-mj[tensorboard]'); metrics.jsonl has every row",
                file=sys.stderr,
            )
        else:
            sinks.append(TensorBoardSink())
    if wandb:
        sinks.append(WandbSink(config))
    return sinks
