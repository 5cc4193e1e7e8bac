"""A process pool with one overall progress bar, for the experiments' many independent runs."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

import torch
from tqdm import tqdm


def _init_worker() -> None:
    # Each worker gets one core's worth of threads; the pool supplies the parallelism.
    torch.set_num_threads(1)


def _call_with_progress(fn: Callable[..., Any], args: tuple, queue: Any) -> Any:
    return fn(*args, report=queue.put)


def run_in_pool(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    total: int,
    unit: str,
    desc: str,
    workers: int,
    progress: bool = True,
) -> list[Any]:
    """Calls `fn(*job, report=...)` for every job, in worker processes, with one progress bar.

    `fn` must be a module-level function (it is pickled to the workers) and call `report(n)` as
    it completes `n` more of the bar's `total` units. With `workers == 1` the jobs run in this
    process, which is what tests and debuggers want.

    Returns:
        Per job, in job order: what `fn` returned, or the exception it raised.
    """
    bar = tqdm(total=total, unit=unit, desc=desc, disable=not progress, smoothing=0.05)
    results: list[Any] = [None] * len(jobs)
    if workers <= 1:
        _init_worker()
        for i, job in enumerate(jobs):
            try:
                results[i] = fn(*job, report=bar.update)
            except Exception as exc:  # noqa: BLE001 - reported per job, the others go on
                results[i] = exc
        bar.close()
        return results

    context = get_context("spawn")  # fork after torch is loaded can deadlock its thread pools
    with context.Manager() as manager:
        queue = manager.Queue()
        done = threading.Event()

        def drain() -> None:
            while not done.is_set() or not queue.empty():
                try:
                    bar.update(queue.get(timeout=0.2))
                except Exception:  # noqa: BLE001 - queue.Empty through the manager proxy
                    continue

        drainer = threading.Thread(target=drain, daemon=True)
        drainer.start()
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker) as pool:
            futures = {
                pool.submit(_call_with_progress, fn, job, queue): i for i, job in enumerate(jobs)
            }
            for future in as_completed(futures):
                i = futures[future]
                try:
                    results[i] = future.result()
                except Exception as exc:  # noqa: BLE001
                    results[i] = exc
        done.set()
        drainer.join()
    bar.close()
    return results
