"""``gvhc synth --corrupt SPEC``: which corrupted copy of a benchmark folder a spec names, and writing it.

Specs: ``default`` (depth and masks: ``corrupt.py``) -> OUT-corrupt; ``images`` (every image kind:
``image_corrupt.py``) -> OUT-images; kinds such as ``h264`` or ``blur,noise`` -> OUT-h264, OUT-blur-noise;
``all`` (depth, masks and every image kind) -> OUT-all; ``fps=30`` (the clip resampled, its own ground
truth) -> OUT-fps30; ``none`` -> nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from gvhc.offline.synthetic.corrupt import DEFAULT, write_corrupted
from gvhc.offline.synthetic.image_corrupt import (IMAGE_KINDS, ImageCorruption, image_kinds, write_frame_rate_changed,
                                                  write_image_corrupted)
from gvhc.runtime.errors import ConfigError


@dataclass(frozen=True, slots=True)
class CorruptionSpec:
    suffix: str  # of the copy's folder name
    depth: bool = False  # depth and masks (the default corruption)
    image: ImageCorruption | None = None
    fps: float | None = None  # the clip resampled to this rate


def parse_corruption(spec: str, seed: int = 0) -> CorruptionSpec | None:
    """The copy ``spec`` asks for (None for ``none``), or an error naming what is wrong with it."""
    if spec == "none":
        return None
    if spec == "default":
        return CorruptionSpec("-corrupt", depth=True)
    if spec == "all":
        return CorruptionSpec("-all", depth=True, image=image_kinds(("images",), seed))
    if spec.startswith("fps="):
        try:
            fps = float(spec[4:])
        except ValueError:
            raise ConfigError(f"--corrupt {spec}: expected fps=<frames per second>, e.g. fps=30") from None
        return CorruptionSpec(f"-fps{fps:g}", fps=fps)
    kinds = tuple(k.strip() for k in spec.split(",") if k.strip())
    if not kinds:
        raise ConfigError(f"--corrupt {spec!r}: expected default, images, all, fps=N or image kinds "
                          f"({', '.join(IMAGE_KINDS)})")
    return CorruptionSpec("-" + "-".join(kinds), image=image_kinds(kinds, seed))


def write_corruption(out: Path, spec: str, seed: int = 0) -> Path | None:
    """The corrupted copy of the benchmark folder ``out`` that ``spec`` asks for, beside it (None: none)."""
    c = parse_corruption(spec, seed)
    if c is None:
        return None
    dst = out.with_name(out.name + c.suffix)
    if c.fps is not None:
        return write_frame_rate_changed(out, dst, c.fps)
    src = write_corrupted(out, dst, replace(DEFAULT, seed=seed)) if c.depth else out
    if c.image is not None:
        write_image_corrupted(src, dst, c.image)
    return dst
