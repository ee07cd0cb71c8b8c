"""Optional coarser robot meshes for rendering: vertex clustering of the Franka's visual meshes in place.

Why: the kitchen's colour draw is geometry-bound on a CPU rasterizer (Mesa llvmpipe). The robot's 10
visual meshes hold 133.7k of the scene's 141.6k triangles, and hiding them makes the 128 px colour draw
2.2x as fast (benchmarks/bench_kitchen_env.py), far more than its pixels warrant: at 2.5 m a 128 px
pixel spans 1.6 cm, and the meshes carry detail at the millimetre scale. Clustering their vertices in
1 cm cells leaves 16.1k triangles and made the one-pass 128 px render 2.1x cheaper in CPU time
(25.6 against 12.2 frames per CPU-second, 2-core VM, 2026-12-17), changing the image by 0.35 of 255 on
average (0.7% of pixels by more than 10 levels) and the depth by more than 1 cm on 0.1% of pixels.

Off by default (``robot_mesh_cell_mm=None``): DynaMo's images came from the full meshes. Only the
rendering changes: these geoms are visual-only (contype = conaffinity = 0, refused otherwise), so
physics never reads the meshes, and MuJoCo uploads them to the GL context when a renderer is made,
so call this before creating one. The method is the classic cell clustering (one representative per
occupied cell, the members' mean; triangles that collapse are dropped): no mesh library is installed
here, and it needs ~30 lines of numpy.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["robot_visual_geoms", "cluster_visual_meshes", "coarsen_robot"]


def robot_visual_geoms(model: mujoco.MjModel) -> list[int]:
    """The Franka's visual mesh geoms: mesh geoms of group 0 on bodies named ``panda0_*``."""
    out = []
    for g in range(model.ngeom):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or ""
        if (
            model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
            and model.geom_group[g] == 0
            and body.startswith("panda0")
        ):
            out.append(g)
    return out


def cluster_visual_meshes(model: mujoco.MjModel, geoms: list[int], cell_m: float) -> tuple[int, int]:
    """Coarsen the meshes of ``geoms`` in place to one vertex per ``cell_m`` cube; (triangles before, after).

    Each mesh keeps its vertex block (the cluster means overwrite the first member of each cell) and its
    first ``k`` face slots (``mesh_facenum`` shrinks to ``k``), so no array changes size.
    """
    if not (np.isfinite(cell_m) and cell_m > 0):
        raise ValueError(f"cell_m must be a positive length in metres, got {cell_m!r}")
    colliding = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]
    if colliding:
        raise ValueError(f"geoms {colliding} collide: coarsening their meshes would change the physics")
    meshes = sorted({int(model.geom_dataid[g]) for g in geoms})
    users = {int(model.geom_dataid[g]) for g in range(model.ngeom) if g not in set(geoms)}
    shared = sorted(set(meshes) & users)
    if shared:
        raise ValueError(f"meshes {shared} are also used by other geoms; refusing to coarsen them")
    before = after = 0
    for mesh in meshes:
        va, vn = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        fa, fn = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        verts = model.mesh_vert[va : va + vn].astype(np.float64)
        faces = model.mesh_face[fa : fa + fn].copy()
        face_normals = model.mesh_facenormal[fa : fa + fn].copy()
        textured = int(model.mesh_texcoordnum[mesh]) > 0
        face_uv = model.mesh_facetexcoord[fa : fa + fn].copy() if textured else None
        _, first, cell = np.unique(
            np.floor(verts / cell_m).astype(np.int64), axis=0, return_index=True, return_inverse=True
        )
        cell = cell.reshape(-1)
        sums = np.zeros((len(first), 3))
        np.add.at(sums, cell, verts)
        model.mesh_vert[va + first] = (sums / np.bincount(cell)[:, None]).astype(np.float32)
        mapped = first[cell][faces]  # each corner -> its cell's representative vertex
        keep = (
            (mapped[:, 0] != mapped[:, 1]) & (mapped[:, 1] != mapped[:, 2]) & (mapped[:, 0] != mapped[:, 2])
        )
        _, unique = np.unique(np.sort(mapped[keep], axis=1), axis=0, return_index=True)
        kept = np.flatnonzero(keep)[np.sort(unique)]
        model.mesh_face[fa : fa + len(kept)] = mapped[kept]
        model.mesh_facenormal[fa : fa + len(kept)] = face_normals[kept]
        if face_uv is not None:
            model.mesh_facetexcoord[fa : fa + len(kept)] = face_uv[kept]
        model.mesh_facenum[mesh] = len(kept)
        before += fn
        after += len(kept)
    return before, after


def coarsen_robot(model: mujoco.MjModel, cell_mm: float | None) -> tuple[int, int] | None:
    """``--env.robot_mesh_cell_mm`` (or the generator's): cluster the robot's visual meshes in cells of
    ``cell_mm`` (None: leave them) and return (triangles before, after). Call it before a renderer is
    made for ``model``: the renderer's context uploads the meshes."""
    from lerobot_normals.envs.franka_kitchen.gym_env import check_robot_mesh_cell_mm

    if cell_mm is None:
        return None
    return cluster_visual_meshes(model, robot_visual_geoms(model), check_robot_mesh_cell_mm(cell_mm) / 1000.0)
