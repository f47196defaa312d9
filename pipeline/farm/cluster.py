"""Spread a job's frames over Dask distributed workers: chunked tasks, a warm
scene per worker, frame retries, resume, one progress bar and the manifest.

The engine is Dask distributed, not a scheduler of our own: the driver (the
``facerender render`` process) cuts each shot's missing frames into tasks of
``chunk`` frames and submits them to a Dask cluster, either a LocalCluster it
starts and stops itself (``--workers N``) or an existing one
(``--scheduler tcp://HOST:8786``). Dask places the tasks, balances them and
reschedules the tasks of a worker that dies. Workers run :func:`render_task`
from this module; importing it imports ``pipeline``, whose ``__init__``
imports ``rig.backend`` first, so every worker picks its libLLVM before drjit loads.

Worker side (:func:`render_task`): each worker process keeps the
:class:`~pipeline.render.frame_loop.ShotRenderer` of the last :data:`WARM_SHOTS` shots it
rendered (resolved shot, rig, Mitsuba scene) in a module-level cache, so a
shot's scene is built once per worker, not once per task. Dr.Jit's thread
pool in each worker is sized so that workers × threads matches the host's
cores (``--threads`` overrides). Tasks in one process run one at a time (a
lock): a worker started with ``--nthreads 2`` still renders one frame at a time.

Faults (input errors are not faults):

- an input error (:data:`~pipeline.render.frame_loop.INPUT_ERRORS`: a broken rig, an
  unrenderable shot) in a worker is raised by its task (the worker checks the rig at
  the task's frames before the first renders); the driver then cancels the other
  tasks, records the job as failed with the reason and raises it (the CLI's exit 2):
  every attempt of every frame would meet it again. Frames finished before stay.
- a frame that raises is caught in the task and reported as a failed
  attempt (its traceback in ``<out>/logs/<shot>.####.log``); the driver
  resubmits it on its own, up to ``retries`` times, then marks it failed; the
  job goes on and ends with :class:`~pipeline.render.frame_loop.FramesFailed`.
- a worker that dies mid-task: Dask reschedules the task elsewhere
  (``distributed.scheduler.allowed-failures`` deaths at most, default 3); the
  rerun skips the frames already written (by this job, under ``--force``), so
  only the frame in flight is lost. Frames are written under a temporary name
  and renamed once they read back, so no partial EXR gets a final name; stale
  temporary files of a killed worker are removed when the job ends. If Dask
  gives up on a task (KilledWorker), its unfinished frames count as failed
  attempts and go through the retries above.

Faults can be injected for tests through ``FACERENDER_FAULT`` (:mod:`pipeline.render.jobs`);
workers inherit it from the process that starts a LocalCluster. Which shots
and folders a job has is :mod:`pipeline.farm.plan`'s.
"""

from __future__ import annotations

import collections
import os
import queue
import socket
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from urllib.parse import urlparse

from pipeline.shot.frames import chunk
from pipeline.render.jobs import fault_hook_from_env, new_job_id, remove_stale_temporaries
from pipeline.farm.plan import ShotJob
from pipeline.render.frame_loop import (INPUT_ERRORS, FrameResult, FramesFailed, JobProgress, RenderOptions,
                                       ShotRenderer, apply_options, configure_threads, frame_path, job_settings,
                                       record_frames_on_disk, record_result, select_frames,
                                       skip_if_done)
from pipeline.shot.reader import read_shot

# Frames per task by default: small enough to balance the tail of a shot over
# the workers, large enough that Dask's per-task cost (~ms) is noise next to a frame (~s).
DEFAULT_CHUNK = 4
# Shots whose warm state a worker keeps (two: the boundary between shots does not thrash).
WARM_SHOTS = 2


# ----------------------------------------------------------------------------
# Worker side
# ----------------------------------------------------------------------------

_WARM: "collections.OrderedDict[tuple, ShotRenderer]" = collections.OrderedDict()
_RENDER_LOCK = threading.Lock()


def _warm_renderer(shot_path: str, overrides: dict) -> ShotRenderer:
    st = os.stat(shot_path)
    key = (shot_path, st.st_mtime_ns, st.st_size, tuple(sorted(overrides.items())))
    renderer = _WARM.get(key)
    if renderer is None:
        renderer = ShotRenderer(shot_path, RenderOptions(**overrides))
        _WARM[key] = renderer
        while len(_WARM) > WARM_SHOTS:
            _WARM.popitem(last=False)
    _WARM.move_to_end(key)
    return renderer


def _worker_identity() -> tuple[str, str | None]:
    """(name for the manifest, the Dask worker's host) of this process."""
    try:
        from distributed import get_worker

        w = get_worker()
        return f"{w.address} ({socket.gethostname()} pid {os.getpid()})", urlparse(w.address).hostname
    except ValueError:  # not inside a Dask worker
        return f"{socket.gethostname()}:{os.getpid()}", None


def _threads_for(host: str | None, plan: dict) -> int:
    """Dr.Jit threads for this worker: the job's --threads, else this host's
    cores divided by the job's workers on it."""
    if plan.get("threads"):
        return int(plan["threads"])
    per_host = plan.get("workers_per_host", {}).get(host or "", 1)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, per_host))


def render_task(task: dict) -> list[dict]:
    """The Dask task: render ``task['frames']`` of one shot on this worker.

    task: shot (absolute path), shot_index, out_dir, overrides (RenderOptions fields: width, height, spp,
        texture resolution, quality, denoise, write_masks, motion_samples),
        frames, attempts ({frame: n}), preview, force, job_id, plan (threads), topic.
    Returns one :class:`FrameResult` (as a dict) per frame; also sends each as
    an event on ``topic`` for the driver's progress bar.
    """
    import rig.backend  # noqa: F401  (libLLVM before drjit, also in a bare worker)

    worker_name, host = _worker_identity()
    with _RENDER_LOCK:
        configure_threads(_threads_for(host, task["plan"]))
        renderer = _warm_renderer(task["shot"], task["overrides"])
        out_dir = Path(task["out_dir"])
        skip = skip_if_done(out_dir, renderer.shot.name, force=task["force"], job_id=task["job_id"],
                            settings=renderer.settings, pattern=renderer.shot.product_pattern)
        send = _event_sender(task["topic"])

        def on_frame(r: FrameResult) -> None:
            if send is not None:
                send(_to_msg(r, task["shot_index"]))

        results = renderer.render(task["frames"], out_dir, attempts={int(k): v for k, v in task["attempts"].items()},
                                  preview=task["preview"], job_id=task["job_id"], worker=worker_name, skip=skip,
                                  fault=fault_hook_from_env(), on_frame=on_frame)
    return [_to_msg(r, task["shot_index"]) for r in results]


def _event_sender(topic: str | None):
    if not topic:
        return None
    try:
        from distributed import get_worker

        worker = get_worker()
    except ValueError:
        return None
    return lambda msg: worker.log_event(topic, msg)


def _to_msg(r: FrameResult, shot_index: int) -> dict:
    msg = asdict(r)
    msg["path"] = str(r.path)
    msg["shot_index"] = shot_index
    return msg


def _from_msg(msg: dict) -> tuple[int, FrameResult]:
    msg = dict(msg)
    si = msg.pop("shot_index")
    msg["path"] = Path(msg["path"])
    return si, FrameResult(**msg)


# ----------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class FarmOptions:
    """How to distribute: ``scheduler`` (an existing cluster's address) or a
    LocalCluster of ``workers`` processes (None: sized to the machine, see
    :func:`default_workers`), ``threads`` Dr.Jit threads each (None: cores ÷ workers
    per host), ``chunk`` frames per task."""

    workers: int | None = None
    threads: int | None = None
    scheduler: str | None = None
    chunk: int = DEFAULT_CHUNK


def machine_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


# Dr.Jit threads per worker that --workers auto aims for. One worker per 8
# cores: Mitsuba's pool scales well to that many threads on a 512² frame, the
# serial parts of a frame (rig, scene update, EXR + PNG encode) of different
# workers overlap, and a node holds a few scenes, not one per core. On the
# 2-core development machine this gives 1 worker × 2 threads, which measured
# as fast as or faster than 2 × 1 (README, farm figures).
THREADS_PER_AUTO_WORKER = 8


def default_workers(cores: int | None = None) -> int:
    """LocalCluster size for ``--workers auto``: one worker per
    :data:`THREADS_PER_AUTO_WORKER` cores, at least one."""
    return max(1, (cores or machine_cores()) // THREADS_PER_AUTO_WORKER)


@dataclass
class _FrameState:
    job: int
    frame: int
    attempts_seen: set = field(default_factory=set)
    final: FrameResult | None = None


class _Driver:
    """The job's driver: plans the frames (before any cluster starts), submits
    tasks, takes results (events and finished tasks), retries, keeps the manifests."""

    def __init__(self, jobs: list[ShotJob], farm: FarmOptions, progress: bool):
        from pipeline.output.manifest import Manifest

        self.jobs, self.farm, self.progress = jobs, farm, progress
        self.client, self.plan = None, {}
        self.job_id = new_job_id()
        self.topic = f"facerender-{self.job_id}"
        self.events: queue.Queue = queue.Queue()
        self.states: dict[tuple[int, int], _FrameState] = {}
        self.futures: dict = {}
        self.shots: list[tuple] = []  # (shot, todo frames) per job
        self.manifests: dict[Path, Manifest] = {}
        self.settings: list[dict] = []
        # Every shot and frame list is checked before anything is submitted.
        for si, job in enumerate(jobs):
            if job.options.retries < 0:
                raise ValueError(f"retries must be at least 0, got {job.options.retries}")
            shot = apply_options(read_shot(job.shot), job.options)
            frames = select_frames(shot, job.options.frames)
            self.settings.append(job_settings(shot, job.options))
            job.out_dir.mkdir(parents=True, exist_ok=True)
            man = self.manifests.setdefault(job.out_dir.resolve(), Manifest.load(job.out_dir))
            if man.recovered_from is not None:  # a corrupt manifest was moved aside: rebuild from the EXRs
                record_frames_on_disk(man, shot, job.out_dir, self.settings[si])
            man.shot(shot.name, shot.path, self.settings[si])
            skip = skip_if_done(job.out_dir, shot.name, force=job.options.force, job_id=self.job_id,
                                settings=self.settings[si], pattern=shot.product_pattern,
                                preview=job.options.preview, view=shot.view)
            todo = []
            for f in frames:
                st = self.states[(si, f)] = _FrameState(si, f)
                done = skip(f)
                if done is not None:
                    st.final = replace(done, shot=shot.name)
                    record_result(man, st.final, self.settings[si], self.job_id)
                else:
                    todo.append(f)
                    man.set_frame(shot.name, f, status="pending", job=self.job_id)
            self.shots.append((shot, todo))

    @property
    def todo(self) -> int:
        return sum(len(todo) for _, todo in self.shots)

    def _submit(self, si: int, frames: Sequence[int], attempts: dict[int, int]):
        job = self.jobs[si]
        shot, _ = self.shots[si]
        o = job.options
        task = {"shot": str(Path(job.shot).resolve()), "shot_index": si, "out_dir": str(job.out_dir.resolve()),
                "overrides": {k: getattr(o, k) for k in ("width", "height", "spp", "texture_resolution", "quality",
                                                          "denoise", "write_masks", "aovs", "motion_samples")
                              if getattr(o, k) is not None},
                "frames": list(frames), "attempts": {str(f): attempts[f] for f in frames}, "preview": o.preview,
                "force": o.force, "job_id": self.job_id, "plan": self.plan, "topic": self.topic}
        fut = self.client.submit(render_task, task, pure=False, priority=-si,
                                 key=f"facerender-{shot.name}-{frames[0]}-a{attempts[frames[0]]}-{uuid.uuid4().hex[:6]}")
        self.futures[fut] = (si, tuple(frames), dict(attempts))

    def _apply(self, si: int, r: FrameResult) -> None:
        """Take one frame result (from an event or a finished task; idempotent)."""
        st = self.states[(si, r.frame)]
        if st.final is not None:
            return
        job = self.jobs[si]
        man = self.manifests[job.out_dir.resolve()]
        if r.skipped:  # written by this job on a worker that died before reporting it
            st.final = r
            record_result(man, r, self.settings[si], self.job_id)
            self.bar.done(True)
            return
        if r.attempt in st.attempts_seen:
            return
        st.attempts_seen.add(r.attempt)
        record_result(man, r, self.settings[si], self.job_id)
        if r.ok or r.attempt > job.options.retries:
            st.final = r
            self.bar.done(r.ok)
        else:
            self.bar.retry()
            self._submit(si, [r.frame], {r.frame: r.attempt + 1})
        man.save(at_most_every=1.0)

    def _task_failed(self, si: int, frames: tuple, attempts: dict, exc: BaseException) -> None:
        """A task that raised as a whole (KilledWorker, a shot missing on a worker)."""
        shot, _ = self.shots[si]
        job = self.jobs[si]
        skip = skip_if_done(job.out_dir, shot.name, force=job.options.force, job_id=self.job_id,
                            settings=self.settings[si], pattern=shot.product_pattern)
        for f in frames:
            st = self.states[(si, f)]
            if st.final is not None or attempts[f] in st.attempts_seen:
                continue
            done = skip(f)
            if done is not None:
                self._apply(si, replace(done, shot=shot.name))
                continue
            error = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
            self._apply(si, FrameResult(f, frame_path(job.out_dir, shot.name, f, pattern=shot.product_pattern),
                                        False, 0.0, "failed",
                                        attempts[f], "", "", error, "", shot.name))

    def _drain_events(self) -> None:
        while True:
            try:
                _, msg = self.events.get_nowait()
            except queue.Empty:
                return
            si, r = _from_msg(msg)
            self._apply(si, r)

    def run(self, client, plan: dict, where: str) -> list[FrameResult]:
        self.client, self.plan = client, plan
        for man in self.manifests.values():
            man.begin_job({"id": self.job_id, "mode": f"dask {where}", "workers": plan.get("workers"),
                           "threads": self.farm.threads, "chunk": self.farm.chunk,
                           "shots": [str(Path(j.shot).resolve()) for j in self.jobs]})
            man.save()
        name = self.shots[0][0].name if len(self.shots) == 1 else f"{len(self.shots)} shots"
        self.bar = JobProgress(self.todo, f"render {name}", self.progress)
        self.client.subscribe_topic(self.topic, self.events.put)
        try:
            for si, (shot, todo) in enumerate(self.shots):
                for frames in chunk(todo, self.farm.chunk):
                    self._submit(si, frames, {f: 1 for f in frames})
            while self.futures:
                self._drain_events()
                done = [fut for fut in self.futures if fut.done()]
                if not done:
                    time.sleep(0.05)
                for fut in done:
                    si, frames, attempts = self.futures.pop(fut)
                    if fut.status == "finished":
                        for msg in fut.result():
                            self._apply(*_from_msg(msg))
                        continue
                    exc = fut.exception()
                    if isinstance(exc, INPUT_ERRORS):
                        self._drain_events()  # the frames finished before it are recorded done
                        raise exc  # the job ends (below): no retry would get past the input
                    self._task_failed(si, frames, attempts, exc)
                    fut.release()
            self._drain_events()
        except BaseException as exc:
            for fut in list(self.futures):
                fut.cancel()
            why = f"{type(exc).__name__}: {exc}"
            self._finish(**({"error": why} if isinstance(exc, INPUT_ERRORS) else {"interrupted": why}))
            raise
        finally:
            self.bar.close()
            try:
                self.client.unsubscribe_topic(self.topic)
            except Exception:  # the client is already closing
                pass
        return self._finish()

    def _finish(self, interrupted: str | None = None, error: str | None = None) -> list[FrameResult]:
        """End the job in every manifest; ``error``: an input error ended it (frames it did
        not reach stay pending), ``interrupted``: a signal or a fault of the driver did."""
        results = [st.final for st in self.states.values() if st.final is not None]
        stopped = interrupted or error
        if not stopped:  # (stopped early: workers may still be writing; the next job cleans up)
            for job in self.jobs:
                remove_stale_temporaries(job.out_dir)
        for man in self.manifests.values():
            failed = [f"{r.shot}:{r.frame}" for r in results if not r.ok]
            fields = {"failed": ",".join(failed)}
            if interrupted:
                fields["interrupted"] = interrupted
            if error:
                fields["error"] = error
            man.end_job(self.job_id, **fields)
            try:
                man.save()
            except OSError:
                if not stopped:
                    raise
        return sorted(results, key=lambda r: (r.shot, r.frame))


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` processes with one Dask task slot each
    (rendering parallelism is Dr.Jit's pool, not Dask threads); no dashboard."""
    import logging

    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                        silence_logs=logging.ERROR)


def run_farm(jobs: list[ShotJob], farm: FarmOptions = FarmOptions(), *, progress: bool = True,
             client=None) -> list[FrameResult]:
    """Render ``jobs`` on Dask: ``client`` if given, else the cluster at
    ``farm.scheduler``, else a LocalCluster started and stopped here.
    Returns the final result of every frame; raises FramesFailed when some failed."""
    from distributed import Client

    if farm.chunk < 1:
        raise ValueError(f"--chunk must be at least 1, got {farm.chunk}")
    if farm.threads is not None and farm.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {farm.threads}")
    driver = _Driver(jobs, farm, progress)
    if driver.todo == 0:  # nothing missing: no cluster to start
        results = driver._finish()
    else:
        cluster = None
        own_client = client is None
        try:
            if client is None:
                if farm.scheduler:
                    client = Client(farm.scheduler, timeout="20s")
                    where = farm.scheduler
                else:
                    workers = farm.workers or default_workers()
                    if workers < 1:
                        raise ValueError(f"--workers must be at least 1 for a LocalCluster, got {workers}")
                    cluster = local_cluster(workers)
                    client = Client(cluster)
                    where = f"LocalCluster({workers} workers)"
            else:
                where = str(client.scheduler.address)
            infos = client.scheduler_info(n_workers=-1)["workers"] if _accepts_n_workers(client) else \
                client.scheduler_info()["workers"]
            per_host = collections.Counter(w.get("host", "") for w in infos.values())
            plan = {"threads": farm.threads, "workers_per_host": dict(per_host), "workers": len(infos)}
            results = driver.run(client, plan, where)
        finally:
            if own_client and client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    if any(not r.ok for r in results):
        raise FramesFailed(results)
    return results


def _accepts_n_workers(client) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


__all__ = ["FarmOptions", "run_farm", "render_task", "local_cluster", "default_workers", "DEFAULT_CHUNK"]
