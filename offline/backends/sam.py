"""SAM 3 and SAM 2 mask back-ends.

SAM 3 segments by text ("humanoid robot") through ``transformers`` (Sam3VideoModel): every instance the
prompt finds is tracked and their union is the mask. SAM 2 needs a geometric prompt on the first frame:
a box (x0, y0, x1, y1) or a point (x, y) in pixels given by the user, by default the image centre (the
generated video frames the robot). SAM 2 runs through ``transformers`` (Sam2VideoModel; weights: a folder
with a Hugging Face checkpoint) or through the official ``sam2`` package (weights: its .pt checkpoint).
SAM 3 runs through transformers only: the official ``sam3`` package's video-predictor request API is
not wired here.

Pre-processing for SAM 2 is done here, not by transformers' processor (which needs torchvision): resize
to the checkpoint's square input size (bilinear, antialiased), scale to [0, 1], normalise with the
checkpoint's mean and std (preprocessor config in the weights folder; ImageNet's when it has none).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.offline.backends.base import BackendError, BackendUnavailable, check_frames
from gvhc.offline.backends.hub import hub_offline, local_weights, require, torch_device

SAM3_REPO = "facebook/sam3"
SAM2_REPO = "facebook/sam2.1-hiera-large"
SAM2_OFFICIAL_CONFIG = "configs/sam2.1/sam2.1_hiera_l.yaml"
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)
_TRANSFORMERS = "pip install transformers==5.27.1 (pinned in requirements.lock)"


@dataclass(frozen=True, slots=True)
class FramePrompt:
    """A first-frame prompt in pixel coordinates of the original frames."""

    box_xyxy: tuple[float, float, float, float] | None = None
    point_xy: tuple[float, float] | None = None


def first_frame_prompt(box_xyxy: tuple[float, float, float, float] | None, point_xy: tuple[float, float] | None,
                       height: int, width: int) -> FramePrompt:
    """The user's box or point, checked against the frame; the frame centre when neither is given."""
    if box_xyxy is not None and point_xy is not None:
        raise BackendError("sam2: give a first-frame box or a point, not both")
    if box_xyxy is not None:
        x0, y0, x1, y1 = (float(v) for v in box_xyxy)
        if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
            raise BackendError(f"sam2: box {box_xyxy} must satisfy 0 <= x0 < x1 <= {width} and "
                               f"0 <= y0 < y1 <= {height} (pixels of the first frame)")
        return FramePrompt(box_xyxy=(x0, y0, x1, y1))
    if point_xy is not None:
        x, y = (float(v) for v in point_xy)
        if not (0 <= x < width and 0 <= y < height):
            raise BackendError(f"sam2: point {point_xy} is outside the {width}x{height} first frame")
        return FramePrompt(point_xy=(x, y))
    return FramePrompt(point_xy=((width - 1) / 2, (height - 1) / 2))


def _preprocessing(folder: Path, default_size: int) -> tuple[int, int, tuple[float, ...], tuple[float, ...]]:
    """(height, width, mean, std) of the checkpoint's input, from its processor config when it has one."""
    for name in ("video_preprocessor_config.json", "preprocessor_config.json", "processor_config.json"):
        f = folder / name
        if f.is_file():
            cfg = json.loads(f.read_text())
            cfg = cfg.get("video_processor", cfg.get("image_processor", cfg))
            size = cfg.get("size") or {}
            h = int(size.get("height", size.get("longest_edge", default_size)))
            w = int(size.get("width", size.get("longest_edge", default_size)))
            return h, w, tuple(cfg.get("image_mean", _IMAGENET_MEAN)), tuple(cfg.get("image_std", _IMAGENET_STD))
    return default_size, default_size, _IMAGENET_MEAN, _IMAGENET_STD


def sam2_pixels(frames_rgb: np.ndarray, size_hw: tuple[int, int], mean, std, dtype=None):
    """(T,H,W,3) uint8 -> (T,3,h,w) normalised float tensor, the model's input."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames_rgb)).permute(0, 3, 1, 2)
    out = torch.empty((x.shape[0], 3, *size_hw), dtype=torch.float32)
    m = torch.tensor(mean, dtype=torch.float32)[:, None, None]
    s = torch.tensor(std, dtype=torch.float32)[:, None, None]
    for i in range(0, x.shape[0], 16):  # chunks: a whole 720p video as float at once is several GB
        y = F.interpolate(x[i:i + 16].float() / 255.0, size=size_hw, mode="bilinear", align_corners=False,
                          antialias=True)
        out[i:i + 16] = (y - m) / s
    return out if dtype is None else out.to(dtype)


class Sam2Masks:
    """SAM 2 video tracking from one first-frame prompt."""

    name = "sam2"

    def __init__(self, weights: Path | None = None, box_xyxy=None, point_xy=None, device: str = "auto",
                 official_config: str = SAM2_OFFICIAL_CONFIG):
        self.weights, self.box, self.point, self.device = weights, box_xyxy, point_xy, device
        self.official_config = official_config

    def masks(self, frames_rgb: np.ndarray, prompt: str) -> np.ndarray:
        T, H, W = check_frames(frames_rgb, "sam2")
        fp = first_frame_prompt(self.box, self.point, H, W)
        if self.weights is not None and Path(self.weights).is_file():  # a .pt file: the official package
            return self._official(frames_rgb, fp)
        return self._transformers(frames_rgb, fp)

    def _transformers(self, frames_rgb: np.ndarray, fp: FramePrompt) -> np.ndarray:
        T, H, W = frames_rgb.shape[:3]
        require("transformers", "sam2 (transformers)", _TRANSFORMERS)
        folder = local_weights(self.weights, SAM2_REPO, "sam2", "--weights sam2=DIR")
        import torch
        import torch.nn.functional as F

        with hub_offline():
            from transformers import Sam2VideoModel
            from transformers.models.sam2_video.modeling_sam2_video import Sam2VideoInferenceSession

            try:
                model = Sam2VideoModel.from_pretrained(folder, local_files_only=True)
            except (OSError, ValueError) as e:
                raise BackendUnavailable(f"sam2: {folder} is not a transformers Sam2Video checkpoint ({e})") from None
        dev = torch_device(self.device)
        model = model.to(dev).eval()
        s = model.config.image_size
        h, w, mean, std = _preprocessing(folder, s if isinstance(s, int) else s[0])
        session = Sam2VideoInferenceSession(video=sam2_pixels(frames_rgb, (h, w), mean, std), video_height=H,
                                            video_width=W, inference_device=dev, video_storage_device="cpu",
                                            dtype=torch.float32)
        sx, sy = w / W, h / H  # prompt coordinates in the model's resized frame
        if fp.box_xyxy is not None:
            x0, y0, x1, y1 = fp.box_xyxy
            coords, labels = [[x0 * sx, y0 * sy], [x1 * sx, y1 * sy]], [2, 3]  # SAM's box-corner labels
        else:
            coords, labels = [[fp.point_xy[0] * sx, fp.point_xy[1] * sy]], [1]
        obj = session.obj_id_to_idx(1)
        session.add_point_inputs(obj, 0, {"point_coords": torch.tensor([[coords]], dtype=torch.float32),
                                          "point_labels": torch.tensor([[labels]], dtype=torch.int32)})
        session.obj_with_new_inputs = [1]
        out = np.zeros((T, H, W), bool)
        with torch.inference_mode():
            model(inference_session=session, frame_idx=0)
            for o in model.propagate_in_video_iterator(session):
                logits = F.interpolate(o.pred_masks.float(), size=(h, w), mode="bilinear", align_corners=False)
                logits = F.interpolate(logits, size=(H, W), mode="bilinear", align_corners=False)
                out[o.frame_idx] = (logits[0, 0] > 0).cpu().numpy()
        return out

    def _official(self, frames_rgb: np.ndarray, fp: FramePrompt) -> np.ndarray:
        import tempfile

        require("sam2", "sam2 (official package)", "pip install sam2")
        from PIL import Image
        from sam2.build_sam import build_sam2_video_predictor

        import torch

        T, H, W = frames_rgb.shape[:3]
        dev = torch_device(self.device)
        predictor = build_sam2_video_predictor(self.official_config, str(self.weights), device=dev)
        out = np.zeros((T, H, W), bool)
        with tempfile.TemporaryDirectory() as d, torch.inference_mode():
            for i, f in enumerate(frames_rgb):  # the official loader reads a folder of numbered JPEGs
                Image.fromarray(f).save(Path(d) / f"{i:05d}.jpg", quality=95)
            state = predictor.init_state(video_path=d)
            if fp.box_xyxy is not None:
                predictor.add_new_points_or_box(state, frame_idx=0, obj_id=1, box=np.array(fp.box_xyxy, np.float32))
            else:
                predictor.add_new_points_or_box(state, frame_idx=0, obj_id=1,
                                                points=np.array([fp.point_xy], np.float32),
                                                labels=np.array([1], np.int32))
            for i, _ids, logits in predictor.propagate_in_video(state):
                out[i] = (logits[0, 0] > 0).cpu().numpy()
        return out


class Sam3Masks:
    """SAM 3 video segmentation by text prompt through transformers; the union of the instances found."""

    name = "sam3"

    def __init__(self, weights: Path | None = None, device: str = "auto", score_threshold: float = 0.5):
        self.weights, self.device, self.score_threshold = weights, device, score_threshold

    def masks(self, frames_rgb: np.ndarray, prompt: str) -> np.ndarray:
        T, H, W = check_frames(frames_rgb, "sam3")
        if not prompt.strip():
            raise BackendError("sam3: the text prompt is empty (e.g. 'humanoid robot')")
        require("transformers", "sam3", _TRANSFORMERS)
        # transformers' SAM 3 (its ROI-align and its processors) needs torchvision built for this torch
        require("torchvision", "sam3 (transformers' Sam3VideoModel)",
                "pip install torchvision built for the installed torch (the PyTorch wheel index for a CPU or "
                "CUDA build matching torch 2.13.0)")
        folder = local_weights(self.weights, SAM3_REPO, "sam3", "--weights sam3=DIR")
        import torch

        with hub_offline():
            from transformers import Sam3VideoModel, Sam3VideoProcessor

            try:
                processor = Sam3VideoProcessor.from_pretrained(folder, local_files_only=True)
                model = Sam3VideoModel.from_pretrained(folder, local_files_only=True)
            except (OSError, ValueError) as e:
                raise BackendUnavailable(f"sam3: {folder} is not a transformers Sam3Video checkpoint ({e})") from None
        dev = torch_device(self.device)
        model = model.to(dev).eval()
        session = processor.init_video_session(video=frames_rgb, inference_device=dev, processing_device="cpu",
                                               video_storage_device="cpu", dtype=torch.float32)
        processor.add_text_prompt(session, prompt)
        out = np.zeros((T, H, W), bool)
        with torch.inference_mode():
            for o in model.propagate_in_video_iterator(session):
                r = processor.postprocess_outputs(session, o)
                keep = r["scores"] >= self.score_threshold
                if keep.any():
                    out[o.frame_idx] = r["masks"][keep].any(0).cpu().numpy()
        return out
