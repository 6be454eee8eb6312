"""Input back-ends of `gvhc reconstruct`: masks (files, SAM 3, SAM 2) and point maps (files, MoGe-2,
GeometryCrafter) behind one small interface each (base.py); `prepare_inputs` writes their output in the
``files`` formats. Learned back-ends import their packages lazily: importing this package is cheap."""

from gvhc.offline.backends.base import (BackendError, BackendUnavailable, MaskBackend, PointMapBackend, PointMaps,
                                   check_masks, check_point_maps)
from gvhc.offline.backends.prepare import prepare_inputs, read_frames
from gvhc.offline.backends.registry import (MASK_BACKENDS, POINT_BACKENDS, BackendOptions, make_mask_backend,
                                       make_point_backend, parse_floats, parse_weights)

__all__ = ["BackendError", "BackendUnavailable", "MaskBackend", "PointMapBackend", "PointMaps", "check_masks",
           "check_point_maps", "prepare_inputs", "read_frames", "MASK_BACKENDS", "POINT_BACKENDS", "BackendOptions",
           "make_mask_backend", "make_point_backend", "parse_floats", "parse_weights"]
