"""The Gradio front end: a thin layer over `sam.matching.Matcher` and `sam.viz` (the same calls as
`samcli match`). `run_match` is the handler (a plain function, tested directly), `build_demo` the page, `launch`
starts it; the command line is app.py.

Offline by construction: analytics off, the theme's fonts are served by the app itself, no share link.
"""
from __future__ import annotations

import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported

import atexit
import shutil
import tempfile
import threading
import uuid
from pathlib import Path

import cv2
import gradio as gr
import numpy as np
import PIL.Image

from .defaults import DEFAULT_MAX_KEYPOINTS
from .features import detection_threshold_setting
from .io.images import ImageError, decode_image
from .io.weights import DEFAULT_WEIGHTS, weights_path
from .matching import MAX_IMAGE_SIDE, Matcher
from .viz import draw_groups, draw_matches

ASSETS = Path(__file__).resolve().parents[1] / "assets"
EXAMPLES = [[str(ASSETS / "graf1.png"), str(ASSETS / "graf3.png")]]
RANSAC_METHODS = ("homography", "fundamental", "none")
RANSAC_DEFAULT_THRESHOLD = {"homography": 3.0, "fundamental": 1.0, "none": 3.0}  # px, as in samcli match
SAVE_FORMATS = ("npz", "json")
# label in the page -> sam.matching.Matcher's matcher name; θ applies to SAM, the peers keep their own threshold
MATCHER_CHOICES = {"SAM": "sam", "LightGlue (pretrained)": "lightglue", "LighterGlue (pretrained, XFeat)": "xfeat-lighterglue",
                   "Mutual nearest neighbour": "nn-mutual"}
FEATURE_CHOICES = ("auto", "rootsift", "aliked", "xfeat")  # auto: what the matcher was trained on
PICTURE_HEIGHT = 480  # px of each picture (both images scaled to it)

TITLE = "SAM · Scene-Aware Feature Matching"
DESCRIPTION = f"""
# {TITLE}
Match two views of a scene with SAM (Lu et al., ICCV 2023): keypoints (ALIKED with the default weights, RootSIFT
with `sam_sift`) are matched by attention over *image tokens* and two *group tokens*. Upload two images (or pick the example) and press **Match**.

- **Matches**: lines join matched keypoints; RANSAC inliers are coloured by confidence (yellow → green),
  outliers are red.
- **Groups** (the paper's Figure 6): every keypoint is put in one of two groups, *cyan* for the part of
  the scene that both images see (the overlap) and *orange* for the rest. Corresponding regions should fall
  in the same group in both images; this grouping guides the point-level matching.
"""
CSS = """
.gradio-container {max-width: 1500px !important; margin: auto;}
#run-button {min-height: 48px; font-size: 1.05em;}
footer {display: none !important;}
"""

_MATCHERS: dict[tuple, Matcher] = {}
_MATCHERS_LOCK = threading.Lock()
_OUT_DIR: Path | None = None


def get_matcher(weights, max_keypoints: int, matcher: str = "sam", features: str | None = None,
                detection_threshold: float | None = None) -> Matcher:
    """One Matcher per (weights, max_keypoints, matcher, features, detection_threshold), loaded on first use and kept."""
    key = (str(weights_path(weights).resolve()) if matcher == "sam" else None, int(max_keypoints), matcher, features,
           detection_threshold)
    with _MATCHERS_LOCK:
        if key not in _MATCHERS:
            _MATCHERS[key] = Matcher(key[0], key[1], matcher=matcher, features=features, detection_threshold=key[4])
        return _MATCHERS[key]


def _out_dir() -> Path:
    """A private temp folder for the downloads of this process (removed at exit)."""
    global _OUT_DIR
    if _OUT_DIR is None:
        _OUT_DIR = Path(tempfile.mkdtemp(prefix="sam_app_"))
        atexit.register(shutil.rmtree, _OUT_DIR, True)
    return _OUT_DIR


def _read(path, which: str) -> tuple[np.ndarray, tuple[int, int]]:
    """(BGR image, original (W, H)); huge images are decoded at reduced size (sam.io.images.decode_image)."""
    if path is None or (isinstance(path, str) and not path.strip()):
        raise gr.Error(f"Please upload {which}.", title="Missing image")
    try:
        return decode_image(path, grayscale=False)
    except ImageError as e:
        raise gr.Error(f"{which}: {str(e).replace(str(path), Path(path).name)}", title="Unreadable image") from e


def _rgb(bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def notify(notices: list[str]) -> None:
    """Show the Matcher's notices in the page: resizing as info, anything else as a warning."""
    for notice in notices:
        if "resized" in notice:
            gr.Info(notice, title="Image resized")
        else:
            gr.Warning(notice)


def released_threshold(matcher: Matcher) -> float | None:
    """θ the matcher's SAM weights were released with (their config): the page's default, as it is `samcli match`'s;
    None for a peer, which keeps its own threshold."""
    return float(matcher.model.conf["match_threshold"]) if matcher.model is not None else None


def run_match(image0, image1, max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
              match_threshold: float | None = None, ransac: str = "homography",
              ransac_threshold: float = RANSAC_DEFAULT_THRESHOLD["homography"], resize: int = 0,
              save_format: str = "npz", weights=None, matcher: str = "SAM", features: str = "auto",
              detection_threshold: float | None = None):
    """Match two image files and draw them.

    image0, image1: paths of the uploads. resize: long side in px that larger images are downscaled to before
    extraction (0 = the features' matching size, sam.matching.Matcher.long_side: 1024 px for learned features).
    matcher: a label of MATCHER_CHOICES (or its name); features: one of FEATURE_CHOICES. match_threshold: SAM's θ
    (None: the weights' own, `released_threshold`; the peers keep theirs). detection_threshold: the learned
    detectors' score threshold (None: the detector's own, ALIKED 0.2; 0 keeps exactly max_keypoints). Returns (matches picture
    [H, W, 3] RGB, group picture [H, W', 3] RGB (None for matchers without groups), statistics dict, path of the
    saved matches).
    Bad input raises gr.Error (shown in the page); notices become gr.Info / gr.Warning.
    """
    img0, img1 = _read(image0, "the first image")[0], _read(image1, "the second image")[0]  # for the pictures
    if ransac not in RANSAC_METHODS:
        raise gr.Error(f"RANSAC must be one of {', '.join(RANSAC_METHODS)}, not '{ransac}'")
    if save_format not in SAVE_FORMATS:
        raise gr.Error(f"download format must be one of {', '.join(SAVE_FORMATS)}, not '{save_format}'")
    # API callers may send None for a parameter: it means the default
    match_threshold = None if match_threshold is None else float(match_threshold)
    ransac_threshold = RANSAC_DEFAULT_THRESHOLD[ransac] if ransac_threshold is None else float(ransac_threshold)
    max_keypoints = DEFAULT_MAX_KEYPOINTS if max_keypoints is None else int(max_keypoints)
    resize = int(resize or 0)
    resize = resize if resize >= 16 else None  # 0 (and below 16): the features' matching size
    matcher_name = MATCHER_CHOICES.get(matcher or "SAM", matcher)
    if matcher_name not in MATCHER_CHOICES.values():
        raise gr.Error(f"matcher must be one of {', '.join(MATCHER_CHOICES)}, not '{matcher}'")
    features = features or "auto"
    if features not in FEATURE_CHOICES:
        raise gr.Error(f"features must be one of {', '.join(FEATURE_CHOICES)}, not '{features}'")
    if match_threshold is not None and not 0.0 <= match_threshold <= 1.0:
        raise gr.Error(f"match threshold θ must be in [0, 1], not {match_threshold}")
    if ransac_threshold <= 0:
        raise gr.Error(f"RANSAC threshold must be positive, not {ransac_threshold}")
    if max_keypoints < 1:
        raise gr.Error(f"max keypoints must be at least 1, not {max_keypoints}")
    detection_threshold = None if detection_threshold is None else float(detection_threshold)
    if detection_threshold is not None and not 0.0 <= detection_threshold <= 1.0:
        raise gr.Error(f"detection threshold must be in [0, 1] (empty: the detector's own), not {detection_threshold}")
    try:
        matcher = get_matcher(weights or DEFAULT_WEIGHTS, max_keypoints, matcher_name,
                              None if features == "auto" else features, detection_threshold)
        if matcher.model is None or match_threshold is None:  # a peer keeps its own threshold: None
            match_threshold = released_threshold(matcher)
        # matched from the files, decoded as samcli match / match-pairs decode them (the same matches everywhere);
        # the colour decodes above are for the pictures
        result = matcher.match(Path(image0), Path(image1), resize, ransac,
                               ransac_threshold if ransac != "none" else None,
                               match_threshold=match_threshold)
    except (ValueError, FileNotFoundError) as e:
        raise gr.Error(str(e).splitlines()[0]) from e
    notices = list(result.notices)
    if len(result.keypoints0) and len(result.keypoints1) and not len(result.pairs):
        notices.append(f"no matches above θ = {match_threshold:.2f}: try a lower match threshold"
                       if match_threshold is not None else "no matches found")
    notify(notices)

    matches_pic = _rgb(draw_matches(img0, img1, result, height=PICTURE_HEIGHT))
    has_groups = matcher.model is not None  # only SAM assigns keypoints to groups
    groups_pic = _rgb(draw_groups(img0, img1, result, height=PICTURE_HEIGHT)) if has_groups else None
    names = [Path(p).stem for p in (image0, image1)]
    out = _out_dir() / uuid.uuid4().hex / f"matches_{names[0]}_{names[1]}.{save_format}"
    result.save(out)

    stats = result.summary()
    stats["notices"] = notices
    stats["inlier_ratio"] = round(stats["inliers"] / stats["matches"], 3) if stats["inliers"] is not None and stats["matches"] else None
    stats["parameters"] = {"max_keypoints": max_keypoints, "ransac": ransac,
                           "match_threshold": match_threshold,  # SAM's θ; None for a peer
                           "ransac_threshold": ransac_threshold if ransac != "none" else None,
                           "resize": matcher.long_side(resize),
                           "weights": Path(matcher.weights).name if matcher.weights else "pretrained",
                           "matcher": matcher_name, "features": matcher.features,
                           # the score threshold the detector ran at (None for SIFT, which has none)
                           "detection_threshold": detection_threshold_setting(matcher.extractor)[1]}
    # keypoints in group 0 (SAM only)
    stats["overlap_group"] = [int((result.groups0 == 0).sum()), int((result.groups1 == 0).sum())] if has_groups else None
    stats["image_size0"], stats["image_size1"] = list(result.image_size0), list(result.image_size1)
    return matches_pic, groups_pic, stats, str(out)


def image_input(label: str, elem_id: str) -> gr.Image:
    """An upload box whose unreadable files become a clear gr.Error instead of a decoder traceback.
    (Wrapping the instance, not subclassing: a gr.Image subclass makes gradio write a .pyi stub
    next to this module at import time.)"""
    box = gr.Image(label=label, type="filepath", image_mode=None, sources=["upload", "clipboard"], height=300,
                   elem_id=elem_id)
    decode = box.preprocess

    def preprocess(payload):
        try:
            return decode(payload)
        except (PIL.UnidentifiedImageError, OSError, ValueError) as e:
            name = getattr(payload, "orig_name", None) or "the upload"
            raise gr.Error(f"not a readable image: {name}", title="Unreadable image") from e

    box.preprocess = preprocess
    return box


def headline(stats: dict) -> str:
    """One Markdown line with the numbers people look at first."""
    total = sum(stats["timings_ms"].values()) / 1000
    line = f"**{stats['matches']} matches**"
    if stats["inliers"] is not None:
        ratio = f" ({100 * stats['inlier_ratio']:.0f} %)" if stats["inlier_ratio"] is not None else ""
        line = f"**{stats['inliers']} {stats['ransac']} inliers** of {stats['matches']} matches{ratio}"
    groups = (f"{stats['overlap_group'][0]} / {stats['overlap_group'][1]} in the overlap group · "
              if stats.get("overlap_group") else "")
    p = stats.get("parameters", {})
    who = f" · {p['matcher']} on {p['features']}" if p.get("matcher") else ""
    return f"{line} · {stats['keypoints0']} / {stats['keypoints1']} keypoints · {groups}{total:.2f} s{who}"


def build_demo(weights=None) -> gr.Blocks:
    """The page: uploads and parameters on top, the two pictures side by side, then statistics and the
    download. The Match button is also the API endpoint `/match`."""
    weights = str(weights or DEFAULT_WEIGHTS)

    def on_ransac(method):
        return gr.update(value=RANSAC_DEFAULT_THRESHOLD[method], interactive=method != "none")

    theta = released_threshold(get_matcher(weights, DEFAULT_MAX_KEYPOINTS))

    def handler(image0, image1, max_keypoints=DEFAULT_MAX_KEYPOINTS, match_threshold=theta,
                ransac="homography", ransac_threshold=RANSAC_DEFAULT_THRESHOLD["homography"], resize=0, save_format="npz",
                matcher="SAM", features="auto", detection_threshold=None):
        out = run_match(image0, image1, max_keypoints, match_threshold, ransac, ransac_threshold, resize, save_format,
                        weights, matcher, features, detection_threshold)
        return (*out, headline(out[2]))

    with gr.Blocks(title=TITLE, analytics_enabled=False, delete_cache=(3600, 3600)) as demo:
        gr.Markdown(DESCRIPTION, elem_id="intro")
        with gr.Row(equal_height=False):
            with gr.Column(scale=5):
                with gr.Row():
                    image0 = image_input("Image A", "image0")
                    image1 = image_input("Image B", "image1")
                gr.Examples(EXAMPLES, inputs=[image0, image1], label="Example: Graffiti 1 → 3 (Oxford affine set)")
            with gr.Column(scale=2, min_width=300):
                with gr.Row(equal_height=True):
                    matcher = gr.Dropdown(list(MATCHER_CHOICES), value="SAM", label="Matcher", min_width=150,
                                          elem_id="matcher")
                    features = gr.Dropdown(list(FEATURE_CHOICES), value="auto", label="Features", min_width=100,
                                           info="auto: the matcher's own", elem_id="features")
                max_keypoints = gr.Slider(64, 4096, value=DEFAULT_MAX_KEYPOINTS, step=64, label="Max keypoints",
                                          info="per image, strongest first")
                match_threshold = gr.Slider(0.0, 1.0, value=theta, step=0.01,
                                            label="Match threshold θ", info="SAM: keep matches whose confidence exceeds θ")
                with gr.Row(equal_height=True):
                    ransac = gr.Dropdown(list(RANSAC_METHODS), value="homography", label="RANSAC model", min_width=120)
                    ransac_threshold = gr.Number(RANSAC_DEFAULT_THRESHOLD["homography"], minimum=0.1, maximum=50,
                                                 step=0.1, label="threshold (px)", min_width=100)
                with gr.Accordion("More options", open=False):
                    resize = gr.Number(0, minimum=0, maximum=MAX_IMAGE_SIDE, step=16, precision=0,
                                       label="Resize long side (px)",
                                       info="larger images are downscaled to it; 0 = the features' matching size "
                                            "(1024 px for learned features, 1600 for SIFT)")
                    detection_threshold = gr.Number(None, minimum=0, maximum=1, step=0.05, label="Detection threshold",
                                                    info="ALIKED / XFeat keypoint score threshold; empty = the "
                                                         "detector's own (ALIKED 0.2); 0 keeps exactly Max keypoints "
                                                         "(better homographies on blurred or dark images)",
                                                    elem_id="detection-threshold")
                    save_format = gr.Radio(list(SAVE_FORMATS), value="npz", label="Download matches as")
                run = gr.Button("Match", variant="primary", elem_id="run-button")
        summary_out = gr.Markdown("Upload two images, or click the example, then press **Match**.", elem_id="headline")
        with gr.Row(equal_height=True):
            matches_out = gr.Image(label="Matches", show_label=False, type="numpy", format="png", interactive=False,
                                   buttons=["download", "fullscreen"], elem_id="matches")
            groups_out = gr.Image(label="Groups", show_label=False, type="numpy", format="png", interactive=False,
                                  buttons=["download", "fullscreen"], elem_id="groups")
        with gr.Row(equal_height=False):
            stats_out = gr.JSON(label="Statistics", open=True, max_height=260, scale=3, elem_id="stats")
            file_out = gr.File(label="Matches file", scale=2, elem_id="download")

        ransac.change(on_ransac, ransac, ransac_threshold, api_visibility="private")
        run.click(handler, [image0, image1, max_keypoints, match_threshold, ransac, ransac_threshold, resize, save_format,
                            matcher, features, detection_threshold],
                  [matches_out, groups_out, stats_out, file_out, summary_out], api_name="match", concurrency_limit=1)
    return demo


def launch(demo: gr.Blocks, host: str = "127.0.0.1", port: int | None = None, **kwargs):
    """Start the server (theme and CSS go to launch in Gradio 6); returns what gr.Blocks.launch returns."""
    return demo.launch(server_name=host, server_port=port, theme=gr.themes.Soft(primary_hue="teal"), css=CSS,
                       share=False, ssr_mode=False, show_error=True, max_file_size="100mb",
                       footer_links=["api"], **kwargs)


def serve(weights=None, host: str = "127.0.0.1", port: int | None = None):
    """Load the matcher once (bad weights fail here, not on the first click), then serve the page until stopped."""
    get_matcher(weights or DEFAULT_WEIGHTS, DEFAULT_MAX_KEYPOINTS)
    return launch(build_demo(weights), host, port)
