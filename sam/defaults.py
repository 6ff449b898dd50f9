"""Defaults of the user-facing job (`samcli match`, `match-pairs`, the app, `sam.matching.Matcher`), in a module
without imports so that the CLI reads them at start-up without loading the feature extractors."""

# keypoints per image: on rendered scenes SAM-ALIKED gains 2 degrees of pose AUC@10 at 2048 over 1024 and keeps its
# homography F1 (README "Image size"); the eval commands keep 1024 so that their figures stay comparable
DEFAULT_MAX_KEYPOINTS = 2048

# match lines drawn by `samcli match --out` and the app: hundreds of crossing lines hide the images, so the picture
# shows the most confident ones (`--draw-all`: every one); the banner, statistics and saved files keep every match
DRAWN_MATCHES = 150
