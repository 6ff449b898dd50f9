"""The match-pairs job: a list of image pairs into hloc's features.h5 / matches.h5 (`samcli match-pairs`), in
stages joined by those files (hloc style):

1. plan (`read_job_input`, `plan_job`): check everything that can be checked before writing: the pairs file, the image names (images missing
   from both the image folder and features.h5 are listed in one error), existing h5 files (readable, same
   extractor / settings / weights as this run, descriptor size of the model);
2. extract (`extract_features`) the features of every image that features.h5 lacks, once per image (sam.matching.Matcher.extract:
   keypoints in original pixels whatever resizing happens);
3. match (`match_planned_pairs`) the pairs that matches.h5 lacks, B pairs per model call, padded to the largest keypoint count of the
   batch with masks; a pair listed both ways is matched once and its reverse written by inverting the
   (mutual) matches.

Each stage commits its file copy-on-write (sam.io.hloc.H5Committer): a killed run leaves complete files behind
and the next run goes on from the last commit.

The matcher is SAM (the default) or a peer of sam.eval.baselines (pretrained LightGlue on ALIKED, the
nearest-neighbour ratio test on SIFT, ...: `matcher_name`), one pair per call for a peer; every one of them returns
mutual matches, so inverting a reverse pair is exact. With `ray` the extraction and matching stages run as Ray
tasks (sam.distributed) and this process stays the one writer of both files: same files, same commits.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .cancel import check_cancelled
from .defaults import DEFAULT_MAX_KEYPOINTS
from .features import Features, detection_threshold_attr
from .features.base import batch_input, require_descriptor_dim
from .io import hloc
from .io.atomic import remove_stale_temporaries
from .io.images import decode_oriented
from .io.weights import file_sha256
from .matching import Matcher

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass
class MatchPairsReport:
    pairs: int = 0             # distinct pairs in the pairs file
    skipped: int = 0           # already in matches.h5
    matched: int = 0           # run through the model in this run
    inverted: int = 0          # written as the inverse of the reversed pair
    extracted: int = 0         # images whose features were extracted in this run
    reused_features: int = 0   # images whose features came from features.h5
    notices: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


# ---------------------------------------------------------------- batched model calls
@torch.inference_mode()
def match_batch(model, pairs: list[tuple[Features, Features]], device="cpu") -> list[tuple[np.ndarray, np.ndarray]]:
    """(matches0 [N0] int64, matching_scores0 [N0] float32) for each pair, B pairs in one model call.
    Pairs where an image has no keypoints get all -1 without a model call."""
    out: list = [None] * len(pairs)
    todo = []
    for i, (f0, f1) in enumerate(pairs):
        if len(f0) == 0 or len(f1) == 0:
            out[i] = (np.full(len(f0), -1, np.int64), np.zeros(len(f0), np.float32))
        else:
            todo.append(i)
    if todo:
        pred = model({"image0": batch_input([pairs[i][0] for i in todo], device),
                      "image1": batch_input([pairs[i][1] for i in todo], device)})
        m0, s0 = pred["matches0"].cpu().numpy(), pred["matching_scores0"].cpu().numpy()
        for b, i in enumerate(todo):
            n0 = len(pairs[i][0])
            out[i] = (m0[b, :n0].astype(np.int64), s0[b, :n0].astype(np.float32))
    return out


def match_feature_pairs(matcher, pairs: list[tuple[Features, Features]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(matches0 [N0] int64, matching_scores0 [N0] float32) of each pair by `matcher` (sam.matching.Matcher):
    SAM in one padded batch (match_batch), a peer one pair per call."""
    if matcher.model is not None:
        return match_batch(matcher.model, pairs, matcher.device)
    out = []
    for f0, f1 in pairs:
        if len(f0) == 0 or len(f1) == 0:
            out.append((np.full(len(f0), -1, np.int64), np.zeros(len(f0), np.float32)))
        else:
            pred = matcher.match_features(f0, f1)
            out.append((np.asarray(pred["matches0"], np.int64).reshape(-1), np.asarray(pred["matching_scores0"], np.float32).reshape(-1)))
    return out


def matcher_input_dim(matcher) -> int | None:
    """Descriptor size the matcher takes (None: any, the nearest-neighbour rules)."""
    return matcher.model.conf["input_dim"] if matcher.model is not None else matcher.peer.input_dim


def matcher_attrs(matcher) -> dict:
    """matches.h5 root attributes naming what made the matches: SAM's weights and θ (as before peers existed),
    or a peer's name and threshold (its weights are those of a pinned wheel) with weights 'none', so that SAM and
    peer matches are never mixed in one file."""
    if matcher.model is not None:
        return {"sam_weights_sha256": file_sha256(matcher.weights),
                "sam_match_threshold": float(matcher.model.conf["match_threshold"])}
    info = matcher.peer.info
    threshold = info.get("filter_threshold", info.get("ratio"))
    return {"sam_matcher": matcher.matcher_name, "sam_weights_sha256": "none",
            "sam_match_threshold": float(threshold) if threshold is not None else "none"}


# ---------------------------------------------------------------- input checks
def _list_missing(names: list[str], image_dir: Path, pairs_path) -> None:
    missing = [n for n in names if not (image_dir / n).is_file()]
    if missing:
        shown = ", ".join(missing[:5]) + (f" (and {len(missing) - 5} more)" if len(missing) > 5 else "")
        raise FileNotFoundError(f"{len(missing)} image(s) named in {pairs_path} not found in {image_dir}: {shown}")


# ---------------------------------------------------------------- 1. plan
@dataclass
class JobPlan:
    """What a run has to do, decided before anything is written."""

    image_dir: Path
    features_path: Path
    matches_path: Path
    have: dict                 # image name -> keypoint count of valid features already in features.h5
    stale: list                # names with an incomplete features group, to replace
    need: list                 # names to extract
    from_stored: list          # pairs written by inverting their reverse, already in matches.h5
    jobs: list                 # pairs for the model
    reverse_of: dict           # job -> reversed pairs written by inverting its matches
    feature_attrs: dict
    match_attrs: dict


def stored_features(features_path: Path, names: list[str]) -> tuple[dict, list, dict]:
    """(name -> keypoint count of valid features, names with an incomplete group, descriptor size -> a name)."""
    have, stale, dims = {}, [], {}
    if features_path.exists():
        with hloc.open_h5(features_path) as f:
            for n in names:
                valid, count, dim = hloc.feature_group_status(f, n)
                if valid:
                    have[n] = count
                    dims.setdefault(dim, n)
                elif n in f:
                    stale.append(n)
    return have, stale, dims


def pairs_to_match(pairs: list, matches_path: Path, have: dict) -> tuple[set, list, list, dict]:
    """(done, from_stored, jobs, reverse_of): pairs already in matches.h5, pairs whose reverse is stored, pairs
    for the model, and for each of those the reversed pairs listed too (matched once, written inverted)."""
    done, from_stored = set(), []
    if matches_path.exists():
        with hloc.open_h5(matches_path) as f:
            for n0, n1 in pairs:
                if n0 in have and n1 in have:
                    if hloc.match_group_valid(f, hloc.pair_name(n0, n1), have[n0], have[n1]):
                        done.add((n0, n1))
                    elif hloc.match_group_valid(f, hloc.pair_name(n1, n0), have[n1], have[n0]):
                        from_stored.append((n0, n1))
    stored = set(from_stored)
    jobs, reverse_of = [], {}
    for n0, n1 in (p for p in pairs if p not in done and p not in stored):
        if n0 != n1 and (n1, n0) in reverse_of:
            reverse_of[(n1, n0)].append((n0, n1))
        else:
            jobs.append((n0, n1))
            reverse_of[(n0, n1)] = []
    return done, from_stored, jobs, reverse_of


def read_job_input(pairs_path, image_dir, features_path, matches_path) -> list[tuple[str, str]]:
    """The pairs of `pairs_path`, after the checks that need no model (pairs file, image folder, two distinct
    output files): bad input is refused before the model is built."""
    pairs = hloc.read_pairs(pairs_path)
    if not Path(image_dir).is_dir():
        raise FileNotFoundError(f"image folder not found: {image_dir}")
    if Path(features_path).resolve() == Path(matches_path).resolve():
        raise ValueError("--features and --matches must be different files")
    return pairs


def plan_job(pairs: list, pairs_path, image_dir, features_path, matches_path, matcher, resize,
             report: MatchPairsReport) -> JobPlan:
    """Check what needs the model and the stored files (images, existing files' settings and descriptor size) and
    decide what to extract and match, for `pairs` of `read_job_input`. Raises FileNotFoundError / ValueError (one
    line) before anything is written."""
    image_dir, features_path, matches_path = Path(image_dir), Path(features_path), Path(matches_path)
    report.pairs = len(pairs)
    names = list(OrderedDict.fromkeys(n for pair in pairs for n in pair))
    have, stale, dims = stored_features(features_path, names)
    need = [n for n in names if n not in have]
    _list_missing(need, image_dir, pairs_path)
    input_dim = matcher_input_dim(matcher)
    for dim, n in dims.items():
        if input_dim is not None:
            require_descriptor_dim(dim, input_dim, f"{features_path} (e.g. '{n}')", "the model",
                                   ": choose another --features path or delete it")
    feature_attrs = {"sam_extractor": matcher.extractor.name, "sam_max_keypoints": int(matcher.extractor.max_keypoints),
                     "sam_detection_threshold": detection_threshold_attr(matcher.extractor),
                     "sam_resize": matcher.long_side(resize)}
    match_attrs = {**matcher_attrs(matcher), **feature_attrs}
    hloc.check_provenance(features_path, feature_attrs, "features", foreign_ok=True)
    hloc.check_provenance(matches_path, match_attrs, "matches", foreign_ok=True)
    done, from_stored, jobs, reverse_of = pairs_to_match(pairs, matches_path, have)
    report.skipped = len(done)
    report.reused_features = len(names) - len(need)
    return JobPlan(image_dir, features_path, matches_path, have, stale, need, from_stored, jobs, reverse_of,
                   feature_attrs, match_attrs)


# ---------------------------------------------------------------- 2. extract
def extract_image(matcher, path, resize) -> tuple[dict, bool]:
    """(hloc datasets of the image at `path`, whether it was downscaled): the one extraction of an image, in this
    process or in a Ray worker. ImageError for an unreadable image."""
    notices: list = []
    # upright (EXIF orientation applied), huge images decoded reduced; stored in the file's own pixels (sam.io.hloc)
    image, size, orientation = decode_oriented(path)
    feats = matcher.extract(image, resize, notices, size)
    input_dim = matcher_input_dim(matcher)
    if len(feats) and input_dim is not None:
        require_descriptor_dim(feats.descriptors.shape[1], input_dim, matcher.extractor.name, "the model")
    return hloc.features_to_datasets(feats, orientation), bool(notices)


def resized_notice(report: MatchPairsReport, resized: int) -> None:
    if resized:
        report.notices.append(f"{resized} image(s) larger than the matching size were downscaled for extraction "
                              "(keypoints are stored in original pixels)")


def extract_features(plan: JobPlan, matcher, resize, report: MatchPairsReport, progress: Progress,
                     commit_interval: float) -> None:
    """Features of every image in plan.need into features.h5 (committed as it goes, and on interruption)."""
    fw = hloc.H5Committer(plan.features_path, plan.feature_attrs, interval=commit_interval)
    for n in plan.stale:
        fw.delete(n)
    resized = 0
    try:
        for i, n in enumerate(plan.need):
            check_cancelled()
            datasets, was_resized = extract_image(matcher, plan.image_dir / n, resize)
            resized += was_resized
            fw.add(n, datasets)
            report.extracted += 1
            progress("features", i + 1, len(plan.need))
            fw.maybe_commit()
    finally:
        fw.commit()
    resized_notice(report, resized)


# ---------------------------------------------------------------- 3. match
class FeatureCache:
    """Features read from an open features.h5, the `size` most recently used kept in memory."""

    def __init__(self, f, size: int):
        self.f, self.size, self.items = f, size, OrderedDict()

    def __call__(self, name: str) -> Features:
        if name in self.items:
            self.items.move_to_end(name)
            return self.items[name]
        feats = self.items[name] = Features(**hloc.read_feature_arrays(self.f, name, upright=True))
        if len(self.items) > self.size:
            self.items.popitem(last=False)
        return feats


def match_total(plan: JobPlan) -> int:
    """Groups the match stage writes: the jobs, their listed reverses and the pairs inverted from stored ones."""
    return len(plan.jobs) + sum(len(v) for v in plan.reverse_of.values()) + len(plan.from_stored)


def add_inverted_from_stored(plan: JobPlan, mw: hloc.H5Committer, report: MatchPairsReport) -> int:
    """plan.from_stored written as the inverse of their stored reverse; returns how many."""
    if not plan.from_stored:
        return 0
    with hloc.open_h5(plan.matches_path) as fm:
        for n0, n1 in plan.from_stored:
            m1, s1 = hloc.read_match_group(fm, hloc.pair_name(n1, n0))
            mw.add(hloc.pair_name(n0, n1), hloc.matches_to_datasets(*hloc.invert_matches(m1, s1, plan.have[n0])))
            report.inverted += 1
    return len(plan.from_stored)


def add_job_matches(plan: JobPlan, mw: hloc.H5Committer, report: MatchPairsReport, job: tuple[str, str], n1: int,
                    m0: np.ndarray, s0: np.ndarray) -> int:
    """One job's matches and its listed reverses (inverted; `n1` keypoints in image 1); returns groups written."""
    mw.add(hloc.pair_name(*job), hloc.matches_to_datasets(m0, s0))
    report.matched += 1
    written = 1
    for r0, r1 in plan.reverse_of.get(job, []):
        mw.add(hloc.pair_name(r0, r1), hloc.matches_to_datasets(*hloc.invert_matches(m0, s0, n1)))
        report.inverted += 1
        written += 1
    return written


def match_planned_pairs(plan: JobPlan, matcher, batch_size: int, report: MatchPairsReport, progress: Progress,
                        commit_interval: float, feature_cache: int) -> None:
    """Matches of plan.from_stored (inverted) and plan.jobs (B pairs per model call, with their reverses) into
    matches.h5 (committed as it goes, and on interruption)."""
    mw = hloc.H5Committer(plan.matches_path, plan.match_attrs, interval=commit_interval)
    total = match_total(plan)
    written = 0
    try:
        with hloc.open_h5(plan.features_path) as ff:
            load = FeatureCache(ff, feature_cache)
            if plan.from_stored:
                written += add_inverted_from_stored(plan, mw, report)
                progress("matching", written, total)
            for start in range(0, len(plan.jobs), batch_size):
                check_cancelled()
                chunk = plan.jobs[start:start + batch_size]
                feats = [(load(n0), load(n1)) for n0, n1 in chunk]
                for job, (f0, f1), (m0, s0) in zip(chunk, feats, match_feature_pairs(matcher, feats)):
                    written += add_job_matches(plan, mw, report, job, len(f1), m0, s0)
                progress("matching", written, total)
                mw.maybe_commit()
    finally:
        mw.commit()


# ---------------------------------------------------------------- the job
def match_pairs(pairs_path, image_dir, features_path, matches_path, matcher=None, *, weights=None,
                max_keypoints: int = DEFAULT_MAX_KEYPOINTS, batch_size: int | None = None, resize: int | None = None,
                threshold: float | None = None, matcher_name: str = "sam", features: str | None = None,
                superpoint_weights: str | None = None, detection_threshold: float | None = None, device: str = "cpu",
                progress: Progress | None = None, commit_interval: float = 30.0, feature_cache: int = 256,
                dtype: str | None = None, ray: str | None = None, ray_workers: int | None = None,
                ray_threads: int = 1) -> MatchPairsReport:
    """Features and matches of every pair in `pairs_path` into hloc h5 files, resuming a previous run.

    `matcher` (a sam.matching.Matcher) is built from weights / max_keypoints / threshold / matcher_name (sam, or a
    peer: lightglue, nn-ratio, ...) / features (default: what the matcher was trained on) / superpoint_weights /
    detection_threshold (the learned detectors' score threshold, None: each one's default) / device / dtype (the
    network's: auto, or float32 for the reference numerics) when not given. `batch_size` pairs per model call, by
    default 1 on a CPU (one pair already keeps the cores busy, batching only adds padding: README, Performance) and
    8 on CUDA. Raises FileNotFoundError / ValueError (one line) for bad input before
    writing anything.

    `ray` (local | auto | a cluster address; sam.distributed): extraction and matching run as Ray tasks,
    `ray_workers` at a time with `ray_threads` torch threads each, and this process writes the same files.
    """
    t = time.perf_counter()
    report = MatchPairsReport()
    progress = progress or (lambda stage, done, total: None)
    if ray is not None:
        from .distributed import require_ray

        require_ray()  # before any model is built: one line saying how to install it
    if batch_size is None:
        batch_size = 1 if str(matcher.device if matcher is not None else device).startswith("cpu") else 8
    if batch_size < 1:
        raise ValueError(f"batch size must be >= 1, not {batch_size}")
    pairs = read_job_input(pairs_path, image_dir, features_path, matches_path)
    spec = None
    if matcher is None:
        spec = dict(weights=weights, max_keypoints=max_keypoints, threshold=threshold, features=features,
                    superpoint_weights=superpoint_weights, detection_threshold=detection_threshold, device=device,
                    dtype=dtype, matcher=matcher_name)
        matcher = Matcher(**spec)
    plan = plan_job(pairs, pairs_path, image_dir, features_path, matches_path, matcher, resize, report)
    report.seconds["check"] = time.perf_counter() - t
    for path in (plan.features_path, plan.matches_path):
        remove_stale_temporaries(path)
    if ray is not None:
        from .distributed import RayJob

        if spec is None:
            raise ValueError("ray builds the matcher on each worker from its settings: pass weights, max_keypoints, "
                             "... instead of a built matcher")
        with RayJob(ray, ray_workers, ray_threads, spec) as job:
            report.seconds["ray_start"] = job.start_seconds
            t = time.perf_counter()
            job.extract_features(plan, resize, report, progress, commit_interval)
            report.seconds["features"] = time.perf_counter() - t
            t = time.perf_counter()
            job.match_planned_pairs(plan, batch_size, report, progress, commit_interval, feature_cache)
            report.seconds["matching"] = time.perf_counter() - t
        return report
    t = time.perf_counter()
    extract_features(plan, matcher, resize, report, progress, commit_interval)
    report.seconds["features"] = time.perf_counter() - t
    t = time.perf_counter()
    match_planned_pairs(plan, matcher, batch_size, report, progress, commit_interval, feature_cache)
    report.seconds["matching"] = time.perf_counter() - t
    return report
