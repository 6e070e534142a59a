"""The interface every registration method implements, and the registry of methods by name.

A method turns one point cloud into cacheable features (``extract``) and two feature sets into
a transform (``register``). The benchmark harness caches ``extract`` per fragment, so all
arrays it returns must be numpy arrays.
"""

from __future__ import annotations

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


_REGISTRY: dict[str, Callable[..., RegistrationMethod]] = {}


def register_method(name: str):
    """Class decorator adding a method factory to the registry under ``name``."""

    def wrap(factory):
        _REGISTRY[name] = factory
        return factory

    return wrap


def available_methods() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_method(name: str, **options) -> RegistrationMethod:
    """Build a method by name; options the method does not take are ignored."""
    _load_builtin()
    if name not in _REGISTRY:
        raise InputError(f"unknown method '{name}'; choose from {', '.join(sorted(_REGISTRY))}")
    factory = _REGISTRY[name]
    import inspect

    params = inspect.signature(factory).parameters
    return factory(**{k: v for k, v in options.items() if k in params and v is not None})


def _load_builtin() -> None:
    # Importing the modules runs their @register_method decorators.
    import yoho.baselines.fpfh  # noqa: F401
    try:
        import yoho.pipeline  # noqa: F401
    except ImportError:  # pragma: no cover - during bootstrap of the package
        pass
