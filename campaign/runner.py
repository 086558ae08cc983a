"""Run a campaign's chunks on a Dask cluster, writing each as it arrives.

The scheduling, retries and worker supervision are Dask's
(``dask.distributed``): a ``LocalCluster`` on this machine, or any running
scheduler given by address. This module only plans the chunks, submits
the ones not yet on disk and writes each result as soon as it arrives, so
an interrupted campaign continues from the chunks already written.

Layout of ``OUTDIR``::

    campaign.json                       what was run (checked on resume)
    variants/part-SSSSSSSSSSSS-EEEEEEEEEEEE.parquet
                                        rows of variants S .. E-1

``variants/`` is the campaign's own folder: it is created together with
``campaign.json``, and a run refuses an OUTDIR whose ``variants/`` exists
without one. In it, a run removes only chunk files of the same campaign
(name and schema of a chunk) that its plan no longer holds; nothing else
there or in OUTDIR is removed.

A chunk is written to a temp file and renamed, so a file that exists is
complete. A worker that dies mid-chunk loses nothing: the scheduler runs
the chunk again on another worker (and the result is the same, see
:mod:`campaign.chunk`).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import tempfile
import time
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from calib.errors import CalibError, ConfigError
from campaign.chunk import CampaignSpec, run_chunk

__all__ = ["check_campaign_dir", "worker_peak_rss_mib", "ChunkPlan", "plan_chunks", "default_chunk_size", "campaign_key", "run_campaign", "dask_client",
           "chunk_files", "CampaignRun", "BYTES_PER_WINDOW_ROW", "CHUNK_MEMORY_BYTES"]

#: Memory the metrics-only simulation holds per vehicle and row of an open
#: event window (the window's samples, derived signals, temporaries), bytes.
#: Measured about 57 B (0.066 MiB per vehicle on the thesis scenario,
#: ``python bench/batch_memory.py metrics 1000``); with margin.
BYTES_PER_WINDOW_ROW = 160
#: Target memory of one chunk on a worker, bytes.
CHUNK_MEMORY_BYTES = 256 * 2**20
MAX_CHUNK = 1000
#: How long to wait for a scheduler given by address.
CONNECT_TIMEOUT = "10s"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class ChunkPlan:
    """Chunk ``[start, stop)`` of the variant indices."""

    start: int
    stop: int

    @property
    def name(self) -> str:
        return f"part-{self.start:012d}-{self.stop:012d}.parquet"


_CHUNK_NAME = re.compile(r"part-\d{12}-\d{12}\.parquet")


def plan_chunks(n_variants: int, chunk_size: int) -> list[ChunkPlan]:
    """Consecutive chunks covering ``0 .. n_variants-1``."""
    return [ChunkPlan(a, min(a + chunk_size, n_variants)) for a in range(0, n_variants, chunk_size)]


def default_chunk_size(spec: CampaignSpec, n_variants: Optional[int] = None, n_workers: int = 1, *,
                       substeps: int = 4) -> int:
    """Default variants per chunk.

    At most the largest chunk whose simulation stays within
    :data:`CHUNK_MEMORY_BYTES` and at most :data:`MAX_CHUNK` (where the
    per-chunk overhead is already small); that cap alone when
    ``n_variants`` is None. Given ``n_variants``, the fewest chunks within
    the cap are rounded up to a multiple of ``n_workers`` and the variants
    spread evenly over them, so every worker gets work and all finish
    together: 200 variants on 2 workers are 2 chunks of 100, 2500 are 4 of
    625. Chunking never changes a row (:mod:`campaign.chunk`).
    """
    from firmware_sim.closed_loop.metrics import WINDOW_MAX

    window = min(WINDOW_MAX, spec.scenario.duration)
    rows = int(round(window / spec.config.controller.ts)) * substeps + 1
    cap = max(1, min(MAX_CHUNK, CHUNK_MEMORY_BYTES // (BYTES_PER_WINDOW_ROW * rows)))
    if n_variants is None:
        return cap
    workers = max(1, int(n_workers))
    n_chunks = -(-n_variants // cap)
    n_chunks = -(-n_chunks // workers) * workers
    return max(1, -(-n_variants // n_chunks))


def campaign_key(spec: CampaignSpec, chunk_size: int) -> dict:
    """What decides every row of a campaign (everything but its length).

    Two runs with the same key produce the same rows for the same variant
    index, so a campaign can be resumed, or extended to more variants.
    """
    from calib import __version__

    return {
        "format": FORMAT_VERSION,
        "tool_version": __version__,
        "map": {"name": spec.dataset.name, "hash": spec.dataset.hash},
        "scenario": spec.scenario.model_dump(mode="json"),
        "controller": spec.controller,
        "engine": spec.engine,
        "precision": spec.precision if spec.engine == "c" else None,
        "distributions": spec.distributions.as_plain(),
        "chunk_size": chunk_size,
        **({} if spec.sensors is None or spec.sensors.ideal else {"sensors": spec.sensors.model_dump(mode="json")}),
        # Only when the law runs: the keys of the rate limiter's campaigns are the earlier versions'.
        **({"feedforward": "optimal"} if spec.feedforward == "optimal" else {}),
    }


def _key_hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True, allow_nan=False).encode()).hexdigest()


def chunk_files(outdir, plan: list[ChunkPlan]) -> list[Path]:
    """Paths of the chunk files of ``plan`` (in variant order)."""
    return [Path(outdir) / "variants" / c.name for c in plan]


@dataclass
class CampaignRun:
    """What a run did.

    Attributes
    ----------
    plan : list of ChunkPlan
    computed, skipped : int
        Chunks simulated in this run, and found already written.
    seconds : float
        Wall time of the chunks computed in this run, s.
    files : list of Path
    """

    plan: list
    computed: int
    skipped: int
    seconds: float
    files: list


@contextmanager
def dask_client(scheduler: Optional[str] = None, workers: Optional[int] = None):
    """A Dask client: of the scheduler at ``scheduler``, or of a new
    ``LocalCluster`` with ``workers`` single-threaded worker processes.

    Raises
    ------
    ConfigError
        If the scheduler cannot be reached.
    """
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({msg})") from None
        try:
            yield client
        finally:
            client.close()
        return
    # One thread per process: the simulation holds the GIL, so parallelism
    # comes from processes. The dashboard takes a free port (never clashes).
    # The nanny restarts a worker that dies.
    environ = dict(os.environ)
    try:
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client
    finally:
        # The nanny sets its workers' environment (MALLOC_TRIM_THRESHOLD_,
        # OMP_NUM_THREADS, ...) in this process's os.environ: give it back,
        # so later subprocesses of the caller are not affected.
        os.environ.clear()
        os.environ.update(environ)


def _atomic_write(path: Path, data: bytes) -> None:
    """Temp file in the same directory, fsync, rename: ``path`` exists only complete.

    Not :func:`codegen.files.write_files_atomic`: these files are the
    campaign's state, written one by one across runs (a resumed run keeps
    the chunks of the interrupted one), not the output set of one run.
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write_chunk(path: Path, table) -> None:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    _atomic_write(path, buf.getvalue())


def check_campaign_dir(outdir) -> None:
    """Refuse an OUTDIR whose ``variants/`` the campaign did not create.

    ``variants/`` is the campaign's own folder, created together with
    ``campaign.json``: one without it holds someone else's files.

    Raises
    ------
    ConfigError
        One line naming the folder; nothing is written.
    """
    outdir = Path(outdir)
    variants = outdir / "variants"
    if (variants.exists() or variants.is_symlink()) and not (outdir / "campaign.json").exists():
        raise ConfigError(f"{variants}: exists and calib campaign did not write it (no {outdir / 'campaign.json'}); "
                          "nothing written: use another OUTDIR")


def _is_chunk_of(path: Path, spec: CampaignSpec) -> bool:
    """True for a chunk file this campaign writes: a plain file with a chunk's
    name (``part-<12 digits>-<12 digits>.parquet``) and the chunk schema.
    Anything else in ``variants/`` is not the campaign's and stays."""
    import pyarrow.parquet as pq

    from campaign.chunk import chunk_schema

    if not (_CHUNK_NAME.fullmatch(path.name) and path.is_file() and not path.is_symlink()):
        return False
    try:
        return pq.read_schema(path).equals(chunk_schema(spec), check_metadata=False)
    except (OSError, ValueError, TypeError):  # not a Parquet file (pyarrow's errors subclass these)
        return False


def _manifest(outdir: Path, key: dict) -> None:
    """Write ``campaign.json``, or check an existing one matches ``key``."""
    path = outdir / "campaign.json"
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: unreadable campaign manifest ({exc}); remove OUTDIR to start afresh") from None
        if not isinstance(old, dict) or old.get("key") != key:
            diff = sorted(k for k in key if not isinstance(old, dict) or old.get("key", {}).get(k) != key[k])
            raise ConfigError(f"{outdir}: holds a different campaign (differs in {', '.join(diff) or 'format'}); "
                              "use another OUTDIR or remove it to start afresh")
        return
    text = json.dumps({"key": key, "key_sha256": _key_hash(key)}, indent=2, sort_keys=True, allow_nan=False) + "\n"
    _atomic_write(path, text.encode())


def _n_workers(client) -> int:
    """Workers connected to ``client``'s scheduler (at least 1)."""
    return max(1, len(client.scheduler_info().get("workers", {})))


def _recorded_chunk_size(outdir: Path) -> Optional[int]:
    """The chunk size of the campaign ``outdir/campaign.json`` records, if readable."""
    try:
        size = json.loads((outdir / "campaign.json").read_text(encoding="utf-8"))["key"]["chunk_size"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None  # absent or unreadable: _manifest reports an unreadable one
    return size if type(size) is int and size >= 1 else None


def run_campaign(spec: CampaignSpec, n_variants: int, outdir, client, chunk_size: Optional[int] = None,
                 progress: Optional[Callable[[int, int, float], None]] = None,
                 on_chunk: Optional[Callable[[ChunkPlan], None]] = None) -> CampaignRun:
    """Simulate variants ``0 .. n_variants-1`` on ``client``'s cluster.

    Parameters
    ----------
    spec : CampaignSpec
    n_variants : int
    outdir : path
    client : dask.distributed.Client
    chunk_size : int, optional
        Variants per task. Default: the chunk size ``campaign.json`` in
        ``outdir`` records (a resumed or extended campaign keeps its
        chunks), else :func:`default_chunk_size` for ``n_variants`` and the
        cluster's workers.
    progress : callable, optional
        ``progress(done_variants, n_variants, elapsed_s)`` after each chunk.
    on_chunk : callable, optional
        ``on_chunk(chunk)`` after a chunk is written (tests use it to kill
        a worker or interrupt the run).

    Returns
    -------
    CampaignRun
    """
    from dask.distributed import as_completed

    if n_variants < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {n_variants})")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise CalibError(f"{outdir}: exists and is not a directory")
    if chunk_size is None:
        chunk_size = _recorded_chunk_size(outdir) or default_chunk_size(spec, n_variants, _n_workers(client))
    if chunk_size < 1:
        raise CalibError(f"--chunk-size: must be at least 1 (got {chunk_size})")
    key = campaign_key(spec, chunk_size)
    check_campaign_dir(outdir)
    variants = outdir / "variants"
    from codegen.files import missing_folders

    new_dirs = missing_folders(outdir)  # what mkdir creates, OUTDIR first
    new_manifest = not (outdir / "campaign.json").exists()
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        _manifest(outdir, key)
        variants.mkdir(exist_ok=True)
    except OSError as exc:
        # Undo what this call wrote, so nothing is left of it.
        with suppress(OSError):
            if new_manifest:
                (outdir / "campaign.json").unlink(missing_ok=True)
            for folder in new_dirs:
                folder.rmdir()
        raise CalibError(f"{outdir}: cannot write the campaign ({exc.strerror or exc}); nothing written") from None
    plan = plan_chunks(n_variants, chunk_size)
    files = chunk_files(outdir, plan)
    # Chunks of this campaign with another N (the manifest matched): not
    # part of this plan, and they would duplicate rows in variants/.
    keep = {f.name for f in files}
    for stray in sorted(variants.iterdir()):
        if stray.name not in keep and _is_chunk_of(stray, spec):
            stray.unlink()
    todo = [(c, f) for c, f in zip(plan, files) if not f.exists()]
    done = sum(c.stop - c.start for c, f in zip(plan, files) if f.exists())
    t0 = time.perf_counter()
    if progress is not None:
        progress(done, n_variants, 0.0)
    if todo:
        spec_future = client.scatter(spec, broadcast=True, hash=False)
        tag = _key_hash(key)[:16]
        futures = {}
        for c, f in todo:
            fut = client.submit(run_chunk, spec_future, c.start, c.stop, key=f"campaign-{tag}-{c.start}-{c.stop}",
                                retries=1)
            futures[fut] = (c, f)
        try:
            for fut in as_completed(list(futures)):
                c, f = futures.pop(fut)
                _write_chunk(f, fut.result())
                fut.release()
                done += c.stop - c.start
                if progress is not None:
                    progress(done, n_variants, time.perf_counter() - t0)
                if on_chunk is not None:
                    on_chunk(c)
        finally:
            for fut in futures:
                fut.cancel()
    return CampaignRun(plan, len(todo), len(plan) - len(todo), time.perf_counter() - t0, files)


def _peak_rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def worker_peak_rss_mib(client) -> list[float]:
    """Peak resident memory of every worker process so far, MiB (sorted)."""
    return sorted(client.run(_peak_rss_mib).values())
