"""Back-ends by name, their options, and parsers for the command-line forms of those options."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.offline.backends.base import MaskBackend, PointMapBackend

MASK_BACKENDS = ("files", "sam3", "sam2")
POINT_BACKENDS = ("files", "moge2", "geometrycrafter")


@dataclass(frozen=True)
class BackendOptions:
    """weights: back-end name -> local checkpoint (folder or file); box/point: SAM 2's first-frame prompt
    in pixels; device: 'auto', 'cpu', 'cuda', 'cuda:1', ..."""

    weights: dict[str, Path] = field(default_factory=dict)
    box_xyxy: tuple[float, float, float, float] | None = None
    point_xy: tuple[float, float] | None = None
    device: str = "auto"
    moge_fov_x_deg: float | None = None


def make_mask_backend(name: str, files_dir: Path | None, opts: BackendOptions = BackendOptions()) -> MaskBackend:
    if name == "files":
        if files_dir is None:
            raise ConfigError("--masks files needs a folder holding masks.npz (--files-dir DIR)")
        from gvhc.offline.backends.files import FilesMasks

        return FilesMasks(files_dir)
    if name == "sam3":
        from gvhc.offline.backends.sam import Sam3Masks

        return Sam3Masks(opts.weights.get("sam3"), opts.device)
    if name == "sam2":
        from gvhc.offline.backends.sam import Sam2Masks

        return Sam2Masks(opts.weights.get("sam2"), opts.box_xyxy, opts.point_xy, opts.device)
    raise ConfigError(f"--masks {name!r}: expected one of {', '.join(MASK_BACKENDS)}")


def make_point_backend(name: str, files_dir: Path | None, opts: BackendOptions = BackendOptions()) -> PointMapBackend:
    if name == "files":
        if files_dir is None:
            raise ConfigError("--points files needs a folder holding geometry.npz and intrinsics.npz (--files-dir DIR)")
        from gvhc.offline.backends.files import FilesPoints

        return FilesPoints(files_dir)
    if name == "moge2":
        from gvhc.offline.backends.moge import MoGe2Points

        return MoGe2Points(opts.weights.get("moge2"), opts.device, opts.moge_fov_x_deg)
    if name == "geometrycrafter":
        from gvhc.offline.backends.geometrycrafter import GeometryCrafterPoints

        return GeometryCrafterPoints(opts.weights.get("geometrycrafter"), opts.device)
    raise ConfigError(f"--points {name!r}: expected one of {', '.join(POINT_BACKENDS)}")


def parse_weights(items: list[str] | None) -> dict[str, Path]:
    """['sam3=/ckpt/sam3', 'moge2=/ckpt/model.pt'] -> {'sam3': Path(...), ...}."""
    out: dict[str, Path] = {}
    known = set(MASK_BACKENDS + POINT_BACKENDS) - {"files"}
    for item in items or []:
        name, sep, path = item.partition("=")
        if not sep or not path or name not in known:
            raise ConfigError(f"--weights {item!r}: expected NAME=PATH with NAME one of {', '.join(sorted(known))}")
        out[name] = Path(path).expanduser()
    return out


def parse_floats(text: str | None, n: int, option: str) -> tuple[float, ...] | None:
    """'10,20,300,400' -> (10.0, 20.0, 300.0, 400.0) for an option that takes n comma-separated numbers."""
    if text is None:
        return None
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != n:
        raise ConfigError(f"{option} {text!r}: expected {n} comma-separated numbers")
    return v
