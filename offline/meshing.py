"""Scene aggregation and meshing (GVHC paper §4.4, eq. 14-16), Open3D, the paper's parameters.

Static, finite points (eq. 14) within a horizontal radius r of the robot's median position in their
frame (eq. 15-16) are pooled, voxel-downsampled, cleaned of statistical outliers, given normals (turned
towards the cameras that saw them), meshed by Poisson reconstruction, trimmed of low-density vertices, reduced to the largest connected component,
cut back to where the data is (Poisson invents surface past it) and Taubin-smoothed, then written as STL.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError


class MeshingError(GvhcError, RuntimeError):
    """Too few points to mesh, or Poisson produced nothing usable."""


@dataclass(frozen=True, slots=True)
class MeshConfig:
    radius_m: float = 1.0
    voxel_m: float = 0.02
    outlier_neighbors: int = 20
    outlier_std: float = 2.0
    normal_radius_m: float = 0.1
    normal_max_nn: int = 30
    poisson_depth: int = 7
    density_quantile: float = 0.05
    taubin_iters: int = 10
    # not in the paper: Poisson closes the surface past the data (a bowl rising at the edges of the
    # covered disc); vertices farther than this from every input point are cut away. 0 keeps them.
    max_distance_m: float = 0.05


def aggregate_frame(static_pts: np.ndarray, robot_pts: np.ndarray, radius_m: float) -> np.ndarray:
    """One frame's share (eq. 14-16): static points (N, 3) within radius_m horizontally of the median of
    the robot's points (M, 3); aligned metric frame, z up. No robot points: nothing."""
    static_pts = static_pts[np.isfinite(static_pts).all(axis=1)]
    robot_pts = robot_pts[np.isfinite(robot_pts).all(axis=1)]
    if len(robot_pts) == 0:
        return np.zeros((0, 3))
    m_t = np.median(robot_pts[:, :2], axis=0)  # eq. 15
    return static_pts[np.linalg.norm(static_pts[:, :2] - m_t, axis=1) < radius_m]  # eq. 16


def aggregate(Z: np.ndarray, static: np.ndarray, robot: np.ndarray, radius_m: float) -> np.ndarray:
    """(N, 3) pooled static points near the robot. Z (T, H, W, 3) aligned metric points (z up);
    static, robot (T, H, W) bool masks (S_t and D_t). Frames without robot pixels contribute nothing."""
    out = [aggregate_frame(Z[t][static[t]], Z[t][robot[t]], radius_m) for t in range(len(Z))]
    if not any(len(o) for o in out):
        raise MeshingError("no frame shows the robot: nothing to aggregate around")
    return np.concatenate(out)


def orient_normals(points: np.ndarray, normals: np.ndarray, viewpoints: np.ndarray) -> np.ndarray:
    """(N, 3) normals flipped to face the nearest of the viewpoints (K, 3): a surface is seen from its front."""
    from scipy.spatial import cKDTree

    _, k = cKDTree(viewpoints).query(points)
    flip = np.einsum("ij,ij->i", normals, viewpoints[k] - points) < 0
    out = normals.copy()
    out[flip] *= -1
    return out


def mesh_points(points: np.ndarray, cfg: MeshConfig = MeshConfig(), viewpoints: np.ndarray | None = None):
    """Open3D TriangleMesh from (N, 3) points, per §4.4. viewpoints: (K, 3) camera centres the points were
    seen from, to orient the normals (default: a point high above the cloud, right for floors only)."""
    import open3d as o3d

    if len(points) < 100:
        raise MeshingError(f"only {len(points)} points to mesh (need at least 100)")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pc = pc.voxel_down_sample(cfg.voxel_m)
    pc, _ = pc.remove_statistical_outlier(cfg.outlier_neighbors, cfg.outlier_std)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn))
    if viewpoints is None or len(viewpoints) == 0:
        pc.orient_normals_towards_camera_location(np.asarray(pc.get_center()) + np.array([0.0, 0.0, 10.0]))
    else:  # towards a point above, a block's far side would face into the block and warp Poisson's surface
        pc.normals = o3d.utility.Vector3dVector(orient_normals(np.asarray(pc.points), np.asarray(pc.normals),
                                                               np.asarray(viewpoints, float)))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=cfg.poisson_depth)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, cfg.density_quantile))
    mesh.remove_unreferenced_vertices()
    clusters, counts, _ = mesh.cluster_connected_triangles()
    clusters = np.asarray(clusters)
    if len(counts) == 0:
        raise MeshingError("Poisson reconstruction produced no triangles")
    mesh.remove_triangles_by_mask(clusters != int(np.argmax(counts)))
    mesh.remove_unreferenced_vertices()
    if cfg.max_distance_m > 0:  # after the largest component: cutting first could split the scene
        from scipy.spatial import cKDTree

        far = cKDTree(np.asarray(pc.points)).query(np.asarray(mesh.vertices), distance_upper_bound=cfg.max_distance_m)[0]
        mesh.remove_vertices_by_mask(~np.isfinite(far))
        mesh.remove_unreferenced_vertices()
    if cfg.taubin_iters > 0:  # Open3D returns NaN vertices for 0 iterations
        mesh = mesh.filter_smooth_taubin(number_of_iterations=cfg.taubin_iters)
    mesh.compute_vertex_normals()
    return mesh


def write_stl(mesh, path: Path) -> Path:
    import open3d as o3d

    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.compute_triangle_normals()
    if not o3d.io.write_triangle_mesh(str(path), mesh):
        raise MeshingError(f"{path}: Open3D could not write the mesh")
    return path
