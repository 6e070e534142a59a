"""The interface every registration method implements, and the table of methods by name.

A method turns one point cloud into cacheable features (``extract``) and two feature sets into
a transform (``register``). The benchmark harness caches ``extract`` per fragment, so all
arrays it returns must be numpy arrays.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
from numpy.typing import NDArray

from yoho.errors import InputError

Features = dict[str, NDArray]
"""Per-cloud features: at least 'keypoints' (K, 3) and 'descriptors' (K, D)."""


@dataclass
class PairOutcome:
    """What a method returns for one pair.

    Attributes:
        T_target_source: (4, 4) estimate mapping source points into the target frame.
        correspondences: (C, 2) putative [source keypoint, target keypoint] index pairs.
        num_inliers: inliers of the final model among the correspondences.
        info: method-specific scalars (iterations, hypotheses, ...).
    """

    T_target_source: NDArray[np.float64]
    correspondences: NDArray[np.int64]
    num_inliers: int
    info: dict = field(default_factory=dict)


class RegistrationMethod(Protocol):
    name: str

    def config(self) -> dict: ...

    def extract(self, points: NDArray, seed: int) -> Features: ...

    def register(self, source: Features, target: Features, seed: int) -> PairOutcome: ...


BUILTIN_METHODS: dict[str, str] = {
    "yoho-o": "yoho.pipeline:YOHO_O",
    "yoho-c": "yoho.pipeline:YOHO_C",
    "yoho-ransac": "yoho.pipeline:YOHO_RANSAC",
    "fpfh-ransac": "yoho.baselines.fpfh:FpfhRansac",
    "kiss-matcher": "yoho.baselines.kiss_matcher:KissMatcher",
}
"""Every method by name -> "module:factory". The modules are imported only when a method is
made, so this module imports none of them (no circle with the pipeline that uses it)."""


def available_methods() -> list[str]:
    return sorted(BUILTIN_METHODS)


def method_factory(name: str) -> Callable[..., RegistrationMethod]:
    """The factory of a method by name; InputError for an unknown name."""
    if name not in BUILTIN_METHODS:
        raise InputError(f"unknown method '{name}'; choose from {', '.join(available_methods())}")
    module, attr = BUILTIN_METHODS[name].split(":")
    return getattr(importlib.import_module(module), attr)


def make_method(name: str, **options) -> RegistrationMethod:
    """Build a method by name; options the method does not take are ignored."""
    factory = method_factory(name)
    params = inspect.signature(factory).parameters
    return factory(**{k: v for k, v in options.items() if k in params and v is not None})
