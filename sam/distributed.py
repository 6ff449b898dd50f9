"""The match-pairs job on a Ray cluster (`samcli match-pairs ... --ray [local|auto|ADDRESS]`, `samcli reconstruct
... --ray`): Ray schedules, this module only cuts the work into tasks and merges what comes back.

* Extraction: the images still missing from features.h5 are cut into shards of a few images; each task carries the
  image files' bytes (no shared file system is assumed: workers never read the image folder) and returns the hloc
  datasets of each image, made by the same function as the one-process run (sam.match_pairs.extract_image).
* Matching: the pairs for the model are cut into shards of whole batches (a multiple of the batch size, so each
  batch is the one the one-process run makes); each task carries the feature arrays of its images, read back from
  features.h5 as the one-process run reads them, and returns matches0 / matching_scores0 per pair.
* The driver (this process) is the one writer: it merges results as they arrive into features.h5 / matches.h5
  through the same sam.io.hloc.H5Committer commits as the one-process run, writes listed reverse pairs by
  inversion, and so resumes the same way (a killed driver leaves complete files; a rerun goes on from them).
  At most `workers` tasks are in flight at once, which bounds the memory of bytes and arrays on their way.
* A task whose worker process dies (a node lost, a killed process) is run again by Ray (`max_retries`); a task
  that fails with an error (an unreadable image) is not retried: the driver commits what it has and raises the
  same one-line error as the one-process run.
* Workers build the matcher once per process from its settings; the weights travel as bytes through Ray's object
  store (a file given by path need not exist on the workers). The `sam-matcher` package itself must be installed
  on every node (`pip install sam-matcher[distributed]`). Each task runs `threads` torch threads: matches equal a
  one-process run's bit for bit when that run uses the same thread count (tests/test_distributed.py).

Fault injection, for the tests only: with SAM_RAY_KILL_WORKER=STAGE:MARKER (STAGE features or matching) the first
worker of that stage to finish one item of its shard creates the file MARKER and kills its own process
(SIGKILL), once: MARKER must be on a file system the workers share with each other (a local cluster's /tmp).
"""
from __future__ import annotations

import os
import signal
import tempfile
import time
from collections import OrderedDict
from pathlib import Path


from .cancel import check_cancelled
from .io import hloc

# no square brackets: the CLI prints errors through rich, which would take "[distributed]" for markup
INSTALL_HINT = "--ray needs Ray, which is not installed: pip install ray (or install sam-matcher with its 'distributed' extra)"
FAULT_ENV = "SAM_RAY_KILL_WORKER"
NICENESS_ENV = "RAY_worker_niceness"  # Ray's own setting, read by the raylet ray.init starts
STAGES = ("features", "matching")
MAX_RETRIES = 3            # Ray reruns a task whose worker died this many times
IMAGES_PER_SHARD = 8       # at most; fewer when that leaves a worker idle
PAIRS_PER_SHARD = 32


def require_ray():
    """The ray module, or RuntimeError (one line: how to install it)."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(INSTALL_HINT) from None
    return ray


def shards(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def shard_size(n: int, workers: int, most: int, multiple: int = 1) -> int:
    """Items per task: at most `most`, few enough that every worker gets about four tasks, a multiple of `multiple`."""
    size = max(1, min(most, -(-n // max(1, 4 * workers))))
    return -(-size // multiple) * multiple


def parse_fault(value: str | None) -> tuple[str, str] | None:
    if not value:
        return None
    stage, _, marker = value.partition(":")
    if stage not in STAGES or not marker:
        raise ValueError(f"{FAULT_ENV}={value}: expected STAGE:MARKER with STAGE one of {', '.join(STAGES)}")
    return stage, marker


def _maybe_die(fault) -> None:
    """Fault injection (module docstring): kill this worker process, once per marker file."""
    if not fault:
        return
    try:
        fd = os.open(fault, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)


# ---------------------------------------------------------------- in the worker
_WORKER: dict = {"key": None, "matcher": None, "dir": None}


def _blob_file(blob: tuple[str, str, bytes] | None) -> str | None:
    """A local copy of a file sent as (name, sha256, bytes), kept for the worker process's life."""
    if blob is None:
        return None
    name, sha, data = blob
    if _WORKER["dir"] is None:
        _WORKER["dir"] = tempfile.TemporaryDirectory(prefix="sam-ray-")
    path = Path(_WORKER["dir"].name) / sha / name
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return str(path)


def worker_matcher(spec: dict, blobs: list, threads: int):
    """The worker process's matcher for `spec` (built once; rebuilt only for other settings)."""
    import ray
    import torch

    torch.set_num_threads(threads)
    key = repr(sorted(spec.items()))  # settings, weights by their sha256
    if _WORKER["key"] != key:
        from .matching import Matcher

        kwargs = {k: v for k, v in spec.items() if not k.endswith("_sha")}
        for k, ref in zip(("weights", "superpoint_weights"), blobs):
            if ref is not None:
                kwargs[k] = _blob_file(ray.get(ref))
        _WORKER["matcher"], _WORKER["key"] = None, None
        _WORKER["matcher"] = Matcher(**kwargs)
        _WORKER["key"] = key
    return _WORKER["matcher"]


def extract_task(spec: dict, blobs: list, threads: int, items: list, resize, fault) -> list:
    """[(name, datasets, resized)] of the images (name, bytes); the first unreadable one ends the list with
    (name, None, (error class name, message with the image's path as '\\0'))."""
    from .io.images import ImageError
    from .match_pairs import extract_image

    matcher = worker_matcher(spec, blobs, threads)
    out = []
    with tempfile.TemporaryDirectory(prefix="sam-ray-images-") as tmp:
        for k, (name, data) in enumerate(items):
            path = Path(tmp) / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
            try:
                datasets, resized = extract_image(matcher, path, resize)
            except (ImageError, ValueError) as e:
                kind = "ImageError" if isinstance(e, ImageError) else "ValueError"
                out.append((name, None, (kind, str(e).replace(str(path), "\0"))))
                return out
            finally:
                path.unlink(missing_ok=True)
            out.append((name, datasets, resized))
            if k == 0:
                _maybe_die(fault)
    return out


def match_task(spec: dict, blobs: list, threads: int, jobs: list, feats: dict, batch_size: int, fault) -> list:
    """[(matches0 int64, matching_scores0 float32)] of each job (name0, name1), `batch_size` pairs per call, the
    batches starting at the shard's first job."""
    from .features import Features
    from .match_pairs import match_feature_pairs

    matcher = worker_matcher(spec, blobs, threads)
    built = {n: Features(**arrays) for n, arrays in feats.items()}
    out = []
    for start in range(0, len(jobs), batch_size):
        chunk = jobs[start:start + batch_size]
        out += match_feature_pairs(matcher, [(built[n0], built[n1]) for n0, n1 in chunk])
        if start == 0:
            _maybe_die(fault)
    return out


# ---------------------------------------------------------------- in the driver
class RayJob:
    """A connection to Ray (`address`: local starts a cluster on this machine with `workers` x `threads` CPUs
    and stops it at the end; auto or an address joins a running one, where `workers` defaults to its CPUs /
    `threads`) and the two distributed stages of sam.match_pairs."""

    def __init__(self, address: str, workers: int | None, threads: int, spec: dict):
        self.ray = require_ray()
        if workers is not None and workers < 1:
            raise ValueError(f"--ray-workers must be at least 1, not {workers}")
        if threads < 1:
            raise ValueError(f"--ray-threads must be at least 1, not {threads}")
        if not address:
            raise ValueError("--ray needs local, auto or a cluster address (ray://HOST:PORT or HOST:PORT)")
        self.address, self.workers, self.threads = address, workers, threads
        self.spec = dict(spec)
        self.fault = parse_fault(os.environ.get(FAULT_ENV))
        self.started = False
        self.start_seconds = 0.0
        self._blob_refs: list = [None, None]

    # connection
    def __enter__(self):
        ray = self.ray
        t = time.perf_counter()
        if not ray.is_initialized():
            quiet = dict(log_to_driver=False, logging_level="ERROR")
            if self.address == "local":
                n = self.workers or max(1, (os.cpu_count() or 1) // self.threads)
                # Ray runs its workers at nice 15; on a machine shared with other work they then get a sliver of
                # the CPUs (2 workers measured no faster than 1, docs/pipeline.md). This cluster exists only for
                # this job, whose driver mostly waits: its workers run at normal priority (the variable, when set,
                # wins)
                saved = os.environ.get(NICENESS_ENV)
                os.environ.setdefault(NICENESS_ENV, "0")
                try:
                    ray.init(num_cpus=n * self.threads, include_dashboard=False, **quiet)
                finally:
                    if saved is None:
                        os.environ.pop(NICENESS_ENV, None)
            else:
                try:
                    ray.init(address=self.address, **quiet)
                except (ConnectionError, RuntimeError, ValueError) as e:
                    raise RuntimeError(f"cannot join the Ray cluster at '{self.address}': "
                                       f"{str(e).splitlines()[0] if str(e) else e.__class__.__name__}") from None
            self.started = True
        if self.workers is None:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            self.workers = max(1, cpus // self.threads)
        self._send_files()
        self.start_seconds = time.perf_counter() - t
        return self

    def __exit__(self, *exc):
        if self.started:
            self.ray.shutdown()
        return False

    def _send_files(self):
        """Weights (and SuperPoint's) as bytes in the object store; their sha256 names the worker's matcher."""
        from .io.weights import file_sha256, weights_path

        spec = self.spec
        if spec.get("matcher", "sam") in ("sam", "sam-nogroup"):
            path = weights_path(spec.get("weights"))
            spec["weights_sha"] = file_sha256(path)
            self._blob_refs[0] = self.ray.put((path.name, spec["weights_sha"], path.read_bytes()))
        if spec.get("superpoint_weights"):
            path = Path(spec["superpoint_weights"])
            spec["superpoint_weights_sha"] = file_sha256(path)
            self._blob_refs[1] = self.ray.put((path.name, spec["superpoint_weights_sha"], path.read_bytes()))

    def _options(self):
        device = str(self.spec.get("device", "cpu"))
        return dict(num_cpus=self.threads, num_gpus=1 if device.startswith("cuda") else 0, max_retries=MAX_RETRIES,
                    retry_exceptions=False)

    def _fault(self, stage: str):
        return self.fault[1] if self.fault and self.fault[0] == stage else None

    def _run(self, fn, shard_list: list, make_args, on_result, stop=lambda: False) -> None:
        """Each shard as one task of `fn` (at most self.workers at once), `on_result(shard, result)` in the order
        they finish; no new task once `stop()`. A task lost more than MAX_RETRIES times raises RuntimeError."""
        ray = self.ray
        remote = ray.remote(fn).options(**self._options())
        pending: dict = {}
        todo = iter(shard_list)

        def fill():
            if stop():
                return
            for shard in todo:
                pending[remote.remote(*make_args(shard))] = shard
                if len(pending) >= self.workers:
                    return

        try:
            fill()
            while pending:
                check_cancelled()
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    shard = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # a bug in the task: its own exception
                        raise e.as_instanceof_cause() from None
                    except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayError) as e:
                        raise RuntimeError(f"a Ray task died {MAX_RETRIES + 1} times ({e.__class__.__name__}): "
                                           "see the Ray logs of the cluster") from None
                    on_result(shard, result)
                fill()
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    # stage 2: extraction
    def extract_features(self, plan, resize, report, progress, commit_interval: float) -> None:
        from .io.images import ImageError
        from .match_pairs import resized_notice

        fw = hloc.H5Committer(plan.features_path, plan.feature_attrs, interval=commit_interval)
        for n in plan.stale:
            fw.delete(n)
        errors: list = []
        state = {"resized": 0}
        work = shards(plan.need, shard_size(len(plan.need), self.workers, IMAGES_PER_SHARD))
        fault = self._fault("features")

        def make_args(names):
            items = [(n, (plan.image_dir / n).read_bytes()) for n in names]
            return (self.spec, self._blob_refs, self.threads, items, resize, fault)

        def on_result(names, result):
            for name, datasets, extra in result:
                if datasets is None:
                    errors.append((plan.need.index(name), name, extra))
                    continue
                fw.add(name, datasets)
                state["resized"] += bool(extra)
                report.extracted += 1
            progress("features", report.extracted, len(plan.need))
            fw.maybe_commit()

        try:
            # after an unreadable image no new task starts; those already running finish and are kept
            self._run(extract_task, work, make_args, on_result, stop=lambda: bool(errors))
        finally:
            fw.commit()
        resized_notice(report, state["resized"])
        if errors:
            _, name, (kind, message) = min(errors)
            message = message.replace("\0", str(plan.image_dir / name))
            raise (ImageError if kind == "ImageError" else ValueError)(message)

    # stage 3: matching
    def match_planned_pairs(self, plan, batch_size: int, report, progress, commit_interval: float,
                            feature_cache: int) -> None:
        from .match_pairs import add_inverted_from_stored, add_job_matches, match_total

        mw = hloc.H5Committer(plan.matches_path, plan.match_attrs, interval=commit_interval)
        total = match_total(plan)
        state = {"written": 0}
        counts: dict = {}
        cache: OrderedDict = OrderedDict()
        fault = self._fault("matching")
        size = shard_size(len(plan.jobs), self.workers, PAIRS_PER_SHARD, batch_size)
        try:
            with hloc.open_h5(plan.features_path) as ff:
                def arrays(name):
                    if name in cache:
                        cache.move_to_end(name)
                        return cache[name]
                    a = cache[name] = hloc.read_feature_arrays(ff, name, upright=True)
                    counts[name] = len(a["keypoints"])
                    if len(cache) > feature_cache:
                        cache.popitem(last=False)
                    return a

                def make_args(jobs):
                    names = list(OrderedDict.fromkeys(n for job in jobs for n in job))
                    return (self.spec, self._blob_refs, self.threads, jobs, {n: arrays(n) for n in names},
                            batch_size, fault)

                def on_result(jobs, result):
                    for job, (m0, s0) in zip(jobs, result):
                        state["written"] += add_job_matches(plan, mw, report, job, counts[job[1]], m0, s0)
                    progress("matching", state["written"], total)
                    mw.maybe_commit()

                if plan.from_stored:
                    state["written"] += add_inverted_from_stored(plan, mw, report)
                    progress("matching", state["written"], total)
                self._run(match_task, shards(plan.jobs, size), make_args, on_result)
        finally:
            mw.commit()
