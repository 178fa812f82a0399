"""Wall time per named phase, for ``python -m training.bench_train``.

The trainer's phase functions take an optional ``timer``; the default, ``untimed``, costs a
shared ``nullcontext`` per phase, so the training loop itself is not slowed."""

from __future__ import annotations

import contextlib
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager as ContextManager

Timer = Callable[[str], ContextManager]
_NULL = contextlib.nullcontext()


def untimed(name: str) -> ContextManager:
    return _NULL


class PhaseTimer:
    """``with timer("backward"): ...`` adds the block's wall time to ``seconds["backward"]``.

    ``synchronise`` (a GPU's ``torch.cuda.synchronize``) is called as each phase starts and
    ends: a GPU queues its work, and without it the time would land in whichever later
    phase waits for the results."""

    def __init__(self, synchronise: Callable[[], None] | None = None) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._synchronise = synchronise or (lambda: None)

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        self._synchronise()
        start = time.perf_counter()
        try:
            yield
        finally:
            self._synchronise()
            self.seconds[name] += time.perf_counter() - start
            self.calls[name] += 1
