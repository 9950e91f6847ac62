"""Many independent runs (rooms × seeds × settings, a folder of flight logs) on Dask distributed.

`delfly rooms` and `delfly evaluate` hand their runs here as tasks: one plain function and
its picklable arguments per run, importable on every worker (the workers run the same
checkout, `source env.sh`). Where they run:

- `workers` > 1, no scheduler: a Dask LocalCluster of that many worker processes on this
  machine, one thread each (the numeric work is single-threaded BLAS, env.sh), which
  replaced the old `--jobs` process pool;
- `scheduler` (`tcp://HOST:8786`): the scheduler of a running cluster (`dask scheduler` on
  one machine, `dask worker tcp://HOST:8786 --nthreads 1` on each; README);
- `workers` <= 1 and no scheduler: one after the other in this process, without Dask.

The results come back in the order of the tasks whatever order they finish in, so a run on a
cluster writes the same document as one here: each task is deterministic (seeded simulators,
the same code, single-threaded BLAS in every worker as here), and nothing of a task depends
on where or when it ran but its wall time. A progress bar (stderr) counts the finished tasks.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import IO, Any

from delfly_bringup.errors import BringupError

CONNECT_TIMEOUT_S = 30.0


class FleetError(BringupError, RuntimeError):
    """A run of the fleet failed, or the cluster cannot be reached."""


class ProgressBar:
    """`[rooms] [#######.............] 12/48 25% 1:02 elapsed ~3:06 left  gallery seed 3`:
    redrawn in place on a terminal, one line per finished task elsewhere (a log file)."""

    WIDTH = 24

    def __init__(
        self,
        total: int,
        prefix: str,
        stream: IO[str] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = total
        self.prefix = prefix
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self._monotonic = monotonic
        self._started = monotonic()
        self._tty = bool(getattr(self.stream, 'isatty', lambda: False)())

    def line(self, label: str) -> str:
        """The bar after `self.done` tasks, the last of them `label`."""
        share = self.done / self.total if self.total else 1.0
        filled = round(self.WIDTH * share)
        elapsed = self._monotonic() - self._started
        left = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        eta = f' ~{_clock(left)} left' if self.done < self.total and self.done else ''
        return (
            f'[{self.prefix}] [{"#" * filled}{"." * (self.WIDTH - filled)}] '
            f'{self.done}/{self.total} {100 * share:.0f}% {_clock(elapsed)} elapsed{eta}'
            f'  {label}'
        )

    def advance(self, label: str) -> None:
        """One more task finished."""
        self.done += 1
        text = self.line(label)
        if self._tty:
            end = '\n' if self.done >= self.total else ''
            self.stream.write(f'\r\033[K{text}{end}')
        else:
            self.stream.write(text + '\n')
        self.stream.flush()

    def fail(self, label: str) -> None:
        """One more task ended, without a result."""
        ProgressBar.advance(self, f'{label}: FAILED')


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return '?'
    minutes, rest = divmod(int(round(seconds)), 60)
    return f'{minutes}:{rest:02d}'


WALL_TIME_KEYS = ('seconds', 'seconds_for_all_learners', 'learning_seconds')


def without_wall_times(document: Any, leave_out: Sequence[str] = WALL_TIME_KEYS) -> Any:
    """A result document (rooms.json, fleet.json) without its wall times (and any other
    keys of `leave_out`): what must be equal, to the last digit, wherever the runs ran."""
    if isinstance(document, dict):
        return {
            key: without_wall_times(value, leave_out)
            for key, value in document.items()
            if key not in leave_out
        }
    if isinstance(document, list):
        return [without_wall_times(item, leave_out) for item in document]
    return document


def where(workers: int, scheduler: str | None) -> str:
    """Where the tasks run, in words (for the first line of a run)."""
    if scheduler:
        return f'on the Dask cluster at {scheduler}'
    if workers > 1:
        return f'on a local Dask cluster of {workers} worker processes'
    return 'in this process'


def run_tasks(
    function: Callable[..., Any],
    arguments: Sequence[tuple[Any, ...]],
    labels: Sequence[str],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: ProgressBar | None = None,
    on_result: Callable[[int, Any], None] | None = None,
    failures: list[FleetError] | None = None,
) -> list[Any]:
    """`function(*arguments[i])` for every i, where `workers` and `scheduler` say (module
    doc); the results in the order of `arguments`. `on_result(i, result)` sees each one as
    it finishes. A task that raises is named by a FleetError (chained to its exception):
    without `failures` the first one ends the run (the others are cancelled) and is raised;
    with it, each is appended there, its result stays None and the others run on (a
    suite of hours keeps the rooms that finished)."""
    if len(labels) != len(arguments):
        raise ValueError('one label per task')
    results: list[Any] = [None] * len(arguments)

    def failed(index: int, exc: Exception) -> None:
        error = FleetError(f'{labels[index]}: {type(exc).__name__}: {exc}')
        if failures is None:
            raise error from exc
        error.__cause__ = exc
        failures.append(error)
        if progress is not None:
            progress.fail(labels[index])

    def finished(index: int, result: Any) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)
        if progress is not None:
            progress.advance(labels[index])

    if not scheduler and workers <= 1:
        for index, args in enumerate(arguments):
            try:
                result = function(*args)
            except Exception as exc:  # a run that failed: name it, keep its cause
                failed(index, exc)
                continue
            finished(index, result)
        return results
    with _Client(workers, scheduler) as client:
        from dask.distributed import as_completed

        futures = [
            client.submit(function, *args, key=f'delfly-{index}-{_key(labels[index])}', pure=False)
            for index, args in enumerate(arguments)
        ]
        position = {future.key: index for index, future in enumerate(futures)}
        try:
            for future in as_completed(futures):
                index = position[future.key]
                try:
                    result = future.result()
                except Exception as exc:  # raised in the worker, re-raised here
                    failed(index, exc)
                    continue
                finished(index, result)
        except BaseException:
            client.cancel(futures)
            raise
    return results


def _key(label: str) -> str:
    return ''.join(c if c.isalnum() else '-' for c in label)[:60]


class _Client:
    """A Dask client on a LocalCluster of `workers` processes, or on `scheduler`; both
    closed at the end."""

    def __init__(self, workers: int, scheduler: str | None) -> None:
        self.workers = workers
        self.scheduler = scheduler
        self.cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> Any:
        from dask.distributed import Client, LocalCluster

        try:
            if self.scheduler:
                self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
            else:
                self.cluster = LocalCluster(
                    n_workers=self.workers,
                    threads_per_worker=1,
                    processes=True,
                    host='127.0.0.1',
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self.client = Client(self.cluster, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            self.__exit__(None, None, None)
            target = f'at {self.scheduler}' if self.scheduler else 'of a local cluster'
            raise FleetError(f'cannot reach the Dask scheduler {target}: {exc}') from exc
        return self.client

    def __exit__(self, *_: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
