"""The reconstruction run at a glance: a video per stage (videos/) and summary.html beside them."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

from gvhc.offline.alignment import Alignment
from gvhc.offline.progress import Progress, Say
from gvhc.offline.registration import Registration
from gvhc.offline.stage_videos import PointView, depth_image, mask_overlay, render_scene_orbit, write_frames

VIDEOS = (("masks.mp4", "Robot mask (red) and its dilation (yellow): what registration ignores"),
          ("depth.mp4", "Point-map depth (near red, far blue; invalid black)"),
          ("points.mp4", "Registered static points within the meshing radius, aligned world, accumulating"),
          ("mesh.mp4", "The scene mesh with the G1 at its recovered start pose (MuJoCo)"))


def write_stage_videos(run: Path, inputs: Path, reg: Registration, al: Alignment, static: np.ndarray,
                       robot: np.ndarray, points: np.ndarray, valid: np.ndarray, radius_m: float, fps: float,
                       say: Say) -> dict:
    import imageio.v2 as iio

    from gvhc.offline.meshing import aggregate_frame

    out = run / "videos"
    T = len(valid)
    with Progress("videos: masks", T, say) as step:
        write_frames(out / "masks.mp4", (mask_overlay(f, robot[t], static[t])
                                         for t, f in enumerate(iio.get_reader(inputs / "video.mp4")) if t < T),
                     fps, T, step)
    z = points[..., 2]
    z_max = float(np.percentile(z[valid][:: max(1, int(valid.sum() // 200000))], 98)) if valid.any() else 1.0
    with Progress("videos: depth", T, say) as step:
        write_frames(out / "depth.mp4", (depth_image(z[t], valid[t], z_max) for t in range(T)), fps, T, step)
    ok = np.flatnonzero(np.isfinite(reg.T_cam_world[:, 0, 0]))

    def world(t: int, pick: np.ndarray) -> np.ndarray:
        return al.apply(reg.frame_to_world(t, points[t][pick]))

    cloud: list[np.ndarray] = []
    rng = np.random.default_rng(0)
    view = None

    def points_frames():
        nonlocal view
        for t in ok:
            rob = world(t, robot[t])
            part = aggregate_frame(world(t, static[t]), rob, radius_m)
            if len(part) > 4000:
                part = part[rng.choice(len(part), 4000, replace=False)]
            cloud.append(part)
            if view is None:
                centre = np.median(rob, axis=0) if len(rob) else np.zeros(3)
                view = PointView(centre, max(radius_m, 1.0) * 1.5)
            img = view.render(np.concatenate(cloud), (-0.05, 0.6))
            if len(rob):  # the robot itself, red, on top
                sub = rob[:: max(1, len(rob) // 3000)]
                img2 = view.render(sub, (0, 1))
                painted = img2.any(axis=2) & (img2 != 24).any(axis=2)
                img[painted] = [230, 50, 50]
            yield img

    with Progress("videos: registered points", len(ok), say) as step:
        write_frames(out / "points.mp4", points_frames(), fps, len(ok), step)
    say("videos: mesh")
    render_scene_orbit(run / "scene.xml", out / "mesh.mp4")
    return {"videos": [v for v, _ in VIDEOS]}


def _poster(video: Path) -> str:
    """A data URI of the video's middle frame (PNG), so the page shows something without playing."""
    import cv2
    import imageio.v2 as iio

    frames = [f for f in iio.get_reader(video)]
    ok, png = cv2.imencode(".png", np.ascontiguousarray(frames[len(frames) // 2][..., ::-1]))
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode()


def write_summary(run: Path) -> Path:
    """summary.html: stages (time, peak memory, results), the evaluation if there is one, the videos."""
    rows = []
    for name in ("registration", "consistency", "alignment", "mesh", "scene", "videos"):
        meta = run / f"{name}.json"
        if not meta.is_file():
            continue
        m = json.loads(meta.read_text())
        res = ", ".join(f"{k}: {v if not isinstance(v, float) else f'{v:.4g}'}" for k, v in m.get("result", {}).items())
        rows.append(f"<tr><td>{name}</td><td>{m.get('seconds', float('nan')):.1f} s</td>"
                    f"<td>{m.get('peak_memory_mb', float('nan')) / 1024:.2f} GB</td><td>{html.escape(res)}</td></tr>")
    ev = ""
    for cand in sorted(run.glob("eval*.json")):
        d = json.loads(cand.read_text())
        ev += f"<h2>Evaluation ({html.escape(cand.name)})</h2><table>" + "".join(
            f"<tr><td>{html.escape(k)}</td><td>{v:.4g}</td></tr>" if isinstance(v, float) else
            f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in d.items()) + "</table>"
    vids = ""
    for name, caption in VIDEOS:
        p = run / "videos" / name
        if p.is_file():
            vids += (f'<figure><video controls loop muted src="videos/{name}" poster="{_poster(p)}" width="480">'
                     f'</video><figcaption>{html.escape(caption)}</figcaption></figure>')
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>GVHC reconstruction</title><style>"
            "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td{border:1px solid #ccc;"
            "padding:4px 8px}figure{display:inline-block;margin:8px}</style></head><body>"
            f"<h1>Reconstruction: {html.escape(str(run))}</h1><h2>Stages</h2><table><tr><td>stage</td><td>time</td>"
            f"<td>peak memory</td><td>result</td></tr>{''.join(rows)}</table>{ev}<h2>Videos</h2>{vids}</body></html>")
    out = run / "summary.html"
    out.write_text(page)
    return out
