"""Several training sets as one: e.g. homography pairs and depth pairs of rendered scenes (data.train as a list)."""
from __future__ import annotations

import bisect


class DatasetMix:
    """The items of `datasets` one after the other (each keeps its own files and order); `attrs` holds what
    they agree on. Features and descriptor sizes must agree; the teacher counts only when every part has one,
    so that train.teacher_weight never silently trains part of the data without its target."""

    def __init__(self, datasets: list, names: list[str]):
        if not datasets:
            raise ValueError("data.train is an empty list")
        first = datasets[0].attrs
        for d, name in zip(datasets[1:], names[1:]):
            for key in ("features", "descriptor_dim"):
                if key in first and key in d.attrs and str(d.attrs[key]) != str(first[key]):
                    raise ValueError(f"data.train mixes {key} {first[key]} ({names[0]}) and {d.attrs[key]} ({name})")
        self.datasets, self.names = datasets, names
        self.ends = []
        for d in datasets:
            self.ends.append(len(d) + (self.ends[-1] if self.ends else 0))
        self.attrs = {k: v for k, v in first.items() if k in ("features", "descriptor_dim", "num_keypoints")}
        teachers = {str(d.attrs.get("teacher", "")) for d in datasets}
        if len(teachers) == 1 and "" not in teachers:
            self.attrs["teacher"] = teachers.pop()

    def __len__(self):
        return self.ends[-1]

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(i)
        part = bisect.bisect_right(self.ends, i)
        return self.datasets[part][i - (self.ends[part - 1] if part else 0)]
