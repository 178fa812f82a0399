"""Training metrics to TensorBoard (and W&B): every field of metrics.jsonl and eval.jsonl a
scalar, read back with tensorboard's own event reader; a resumed run logs no step twice."""

from __future__ import annotations

import importlib.util
import json
import math
import os

import pytest

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)

from training import train as train_cli  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.loggers import PREFIX, TensorBoardSink, scalars  # noqa: E402

TINY = dict(
    num_envs=4,
    max_steps=10,
    rollout_steps=10,
    width=16,
    num_epochs=1,
    minibatch_size=40,
    eval_every=1,
    eval_episodes=2,
    checkpoint_every=2,
    threads=1,
)
ITERATION = TINY["num_envs"] * TINY["rollout_steps"]


def tiny(**overrides) -> TrainConfig:
    return TrainConfig.from_dict({**TINY, "steps": 2 * ITERATION, **overrides})


def rows(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def events(run) -> EventAccumulator:
    reader = EventAccumulator(str(run / "tensorboard"))
    reader.Reload()
    return reader


def assert_events_hold_the_files(run):
    """Every numeric field of every row is a scalar at the row's step, once, with its value."""
    reader = events(run)
    tags = set(reader.Tags()["scalars"])
    expected: dict[str, dict[int, float]] = {}
    for stream in ("metrics", "eval"):
        for row in rows(run / f"{stream}.jsonl"):
            for tag, value in scalars(row, PREFIX[stream]):
                if not tag.endswith("/step") and math.isfinite(value):
                    expected.setdefault(tag, {})[row["step"]] = value
    assert tags == set(expected)
    for tag, by_step in expected.items():
        logged = reader.Scalars(tag)
        steps = [e.step for e in logged]
        assert steps == sorted(by_step), tag  # each step once, in order
        for event in logged:
            assert event.value == pytest.approx(by_step[event.step], rel=1e-6, abs=1e-6), tag
    return expected


def test_every_field_of_both_files_is_a_scalar(tmp_path):
    run = tmp_path / "run"
    train_cli.train(tiny(), run, progress=False, metric_sinks=[TensorBoardSink()])
    expected = assert_events_hold_the_files(run)
    metrics_row = rows(run / "metrics.jsonl")[0]
    for key in metrics_row:
        if key != "step" and isinstance(metrics_row[key], int | float):
            assert f"train/{key}" in expected
    assert {"eval/mean", "eval/ci_low", "eval/mean_length", "eval/returns"} <= set(expected)
    assert any(tag.startswith("eval/term_returns/") for tag in expected)
    assert len(expected["train/episode_return"]) == 2


def test_a_resumed_run_logs_no_step_twice(tmp_path):
    run = tmp_path / "run"
    train_cli.train(tiny(), run, progress=False, metric_sinks=[TensorBoardSink()])
    # a killed run may have logged past its checkpoint, to the files and the event files
    from torch.utils.tensorboard import SummaryWriter

    with (run / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"iteration": 3, "step": 3 * ITERATION, "bogus": 1.0}) + "\n")
    writer = SummaryWriter(str(run / "tensorboard"))
    writer.add_scalar("train/episode_return", -999.0, 3 * ITERATION)
    writer.close()
    argv = ["--out", str(run), "--resume", "--steps", str(4 * ITERATION), "--quiet"]
    assert train_cli.main(argv + ["--no-record"]) == 0
    expected = assert_events_hold_the_files(run)
    assert sorted(expected["train/iteration"]) == [ITERATION * k for k in (1, 2, 3, 4)]
    assert "train/bogus" not in expected
    values = [e.value for e in events(run).Scalars("train/episode_return")]
    assert -999.0 not in values


def test_train_writes_event_files_by_default_and_not_with_the_flag(tmp_path):
    on, off = tmp_path / "on", tmp_path / "off"
    common = ["--steps", str(ITERATION), "--num-envs", "4", "--rollout-steps", "10"]
    common += ["--max-steps", "10", "--eval-every", "0", "--width", "16", "--quiet"]
    common += ["--threads", "1", "--no-record", "--minibatch-size", "40"]
    assert train_cli.main(["--out", str(on), *common]) == 0
    assert list((on / "tensorboard").glob("events.out.tfevents.*"))
    assert train_cli.main(["--out", str(off), *common, "--no-tensorboard"]) == 0
    assert not (off / "tensorboard").exists()


def test_scalars_flatten_nested_fields_and_lists():
    row = {
        "step": 5,
        "mean": 1.5,
        "ok": True,
        "returns": [1.0, 2.0],
        "term_returns": {"catch": [0.0, 4.0]},
        "note": "text",
        "missing": None,
        "empty": [],
    }
    got = dict(scalars(row, "eval"))
    assert got == {
        "eval/step": 5.0,
        "eval/mean": 1.5,
        "eval/ok": 1.0,
        "eval/returns": 1.5,
        "eval/term_returns/catch": 2.0,
    }


def test_wandb_offline_logs_the_rows(tmp_path, monkeypatch):
    if importlib.util.find_spec("wandb") is None and not os.environ.get("CI"):  # CI has it
        pytest.skip("needs the wandb extra: pip install -e '.[wandb]'")
    import wandb

    from training.loggers import WandbSink

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run"
    cfg = tiny(eval_every=0, steps=ITERATION)
    train_cli.train(cfg, run, progress=False, metric_sinks=[WandbSink(cfg.to_dict())])
    run_id = (run / "wandb-id").read_text().strip()
    offline = list((run / "wandb").glob(f"offline-run-*-{run_id}"))
    assert offline and list(offline[0].glob("*.wandb")), list((run / "wandb").iterdir())
    assert wandb.run is None  # finished

    class Spy(WandbSink):  # the steps the resumed run hands to W&B, per stream
        def open(self, run, rows):
            super().open(run, rows)
            log, self.steps = self.wandb_run.log, []

            def spy(values, step):
                self.steps.append(step)
                log(values, step=step)

            self.wandb_run.log = spy

    resumed = Spy(cfg.to_dict())
    more = tiny(eval_every=0, steps=3 * ITERATION)
    train_cli.train(more, run, progress=False, resume=True, metric_sinks=[resumed])
    assert (run / "wandb-id").read_text().strip() == run_id  # the same W&B run goes on
    assert resumed.steps == [2 * ITERATION, 3 * ITERATION]  # no step twice
    # both runs' files kept: W&B names an offline folder by the second its run started, and
    # a resume within the same second (a tiny run is that fast) gets the name with "-1"
    both = list((run / "wandb").glob(f"offline-run-*-{run_id}*"))
    assert len(both) == 2 and all(list(folder.glob("*.wandb")) for folder in both), both
