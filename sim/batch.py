"""Batches beyond one machine: one executor interface, and Monte Carlo renders of a scene over seeds.

Every batch in hilnav (renders over seeds here, identification over recordings in
:mod:`identify.batch`, the identifier's Monte Carlo noise floor) takes a
:class:`concurrent.futures.Executor`: anything with ``submit(fn, *args) -> future`` whose futures
have ``result()``. :func:`open_executor` gives one:

- no scheduler: a local process pool (``ProcessPoolExecutor``, ``workers`` processes);
- ``tcp://HOST:PORT`` (or any Dask scheduler address, or a ``distributed.LocalCluster``): the
  executor of a Dask ``distributed.Client`` (``Client.get_executor()``), so the same batch runs
  on a cluster. Dask is an optional extra (``pip install 'hilnav[dask]'``), imported only here,
  only when a scheduler is named; without it the error says how to install it.

Every job gets its seed explicitly (never "the next draw" of a shared generator), so a batch gives
the same numbers on one machine or many, in any order of completion. On a cluster the scene file,
the error models it names and the output folder must be reachable from every worker at the same
paths (a shared file system), as for any Dask job that reads and writes files.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nav.exceptions import HilnavError

DASK_HINT = "install the optional extra: pip install 'hilnav[dask]'"


def _dask_client(scheduler: Any, timeout_s: float) -> Any:
    try:
        import distributed
    except ImportError:
        raise HilnavError(
            f"scheduler {scheduler!r} needs Dask distributed, which is not installed; {DASK_HINT}"
        ) from None
    try:
        return distributed.Client(scheduler, timeout=f"{timeout_s:g}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise HilnavError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from None


@contextlib.contextmanager
def open_executor(
    scheduler: Any = None, *, workers: int | None = None, connect_timeout_s: float = 20.0
) -> Iterator[Executor]:
    """An executor for a batch (see the module doc); shut down (and the Dask client closed) on exit.

    ``scheduler``: None (local process pool), a Dask scheduler address (``tcp://host:8786``) or a
    ``distributed.LocalCluster``/``Client``-compatible object Dask's ``Client`` accepts."""
    if workers is not None and workers < 1:
        raise HilnavError(f"workers must be ≥ 1, got {workers}")
    if scheduler is None or scheduler == "":
        ex = ProcessPoolExecutor(max_workers=workers or max(1, min(os.cpu_count() or 1, 8)))
        try:
            yield ex
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
        return
    if isinstance(scheduler, str) and not re.match(r"^[a-z+]+://", scheduler):
        raise HilnavError(f"scheduler {scheduler!r}: give a Dask scheduler address such as tcp://host:8786")
    client = _dask_client(scheduler, connect_timeout_s)
    ex = client.get_executor()
    try:
        yield ex
    finally:
        with contextlib.suppress(Exception):
            ex.shutdown(wait=True)
        client.close()


class InlineExecutor(Executor):
    """Runs each job at ``submit``, in the calling process: the executor for work nested inside a
    batch job (a Dask worker or a pool process must not start a process pool of its own)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future, as a pool would
            f.set_exception(exc)
        return f


def parse_seeds(text: str) -> list[int]:
    """``"1-100"``, ``"3"``, ``"1,4,9-12"`` → the seeds, in order, without repeats."""
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise HilnavError(f"seeds {text!r}: {part!r} is not N or N-M (non-negative integers)")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise HilnavError(f"seeds {text!r}: range {part!r} runs backwards")
        if b - a > 1_000_000:
            raise HilnavError(f"seeds {text!r}: range {part!r} is larger than a million renders")
        out.extend(range(a, b + 1))
    seen: set[int] = set()
    return [s for s in out if not (s in seen or seen.add(s))]


@dataclass(frozen=True)
class RenderJob:
    """One render of a batch: scene (built-in name or path), seed, output path, duration."""

    scene: str
    seed: int
    out: str
    duration_s: float | None = None


def run_render_job(job: RenderJob) -> dict[str, Any]:
    """Render one job (in a worker); a JSON-able summary, or the error text."""
    from sim.render import render_scene

    try:
        s = render_scene(job.scene, job.out, seed=job.seed, duration_s=job.duration_s)
    except HilnavError as exc:
        return {"seed": job.seed, "path": job.out, "error": str(exc)}
    return {"seed": job.seed, "path": job.out, "scene": s.scene, "duration_s": s.duration_s,
            "wall_s": s.wall_s, "cpu_s": s.cpu_s, "frames": dict(s.frames)}  # fmt: skip


def render_jobs(scene: str, seeds: Sequence[int], out_dir: str | Path, duration_s: float | None = None
                ) -> list[RenderJob]:  # fmt: skip
    """The jobs of a render batch: ``<out_dir>/<scene stem>-seed<N>.mcap`` per seed."""
    from sim.scene import load_scene

    load_scene(scene)  # a bad scene fails here, once, not in every worker
    stem = Path(scene).stem if scene.endswith(".toml") else scene
    out = Path(out_dir)
    width = max(len(str(max(seeds))), 3) if seeds else 3
    scene_ref = str(Path(scene).resolve()) if scene.endswith(".toml") else scene
    return [RenderJob(scene_ref, int(s), str((out / f"{stem}-seed{s:0{width}d}.mcap").resolve()), duration_s)
            for s in seeds]  # fmt: skip


def map_jobs(
    executor: Executor,
    fn: Callable[[Any], dict],
    jobs: Sequence[Any],
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Submit every job, collect the results in job order (completion order does not matter)."""
    from concurrent.futures import as_completed

    futs = {executor.submit(fn, j): k for k, j in enumerate(jobs)}
    results: list[dict | None] = [None] * len(jobs)
    done = 0
    for f in as_completed(futs):
        results[futs[f]] = f.result()
        done += 1
        if progress is not None:
            progress(done, len(jobs))
    return [r for r in results if r is not None]


def render_seeds(
    scene: str,
    seeds: Sequence[int],
    out_dir: str | Path,
    *,
    executor: Executor,
    duration_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Monte Carlo renders of ``scene``, one per seed, into ``out_dir`` (created)."""
    if not seeds:
        raise HilnavError("no seeds to render")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"cannot create the output folder {out}: {exc.strerror}") from None
    return map_jobs(executor, run_render_job, render_jobs(scene, seeds, out, duration_s), progress)
