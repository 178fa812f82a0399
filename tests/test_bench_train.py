"""``bench_train --bare``: the bare forward+backward in both precisions, at tiny size."""

from __future__ import annotations

from training import bench_train


def test_bare_prints_both_precisions_and_widths(capsys):
    assert bench_train.bare_precisions(rows=32, reps=1) == 0
    out = capsys.readouterr().out
    for width in (256, 512):
        line = next(row for row in out.splitlines() if f"width {width}:" in row)
        assert "fp32" in line and "bf16" in line and "bf16 / fp32 time" in line


def test_the_phase_timer_waits_for_the_device_at_each_phase_edge():
    """On a GPU, work is queued: the timer synchronises as a phase starts and as it ends, so
    each phase's time is its own and not the next phase's that waits for it."""
    from training.timing import PhaseTimer

    edges = []
    timer = PhaseTimer(lambda: edges.append(len(edges)))
    with timer("forward"):
        assert edges == [0]
    assert edges == [0, 1] and timer.calls["forward"] == 1 and timer.seconds["forward"] >= 0
