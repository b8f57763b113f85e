#!/usr/bin/env python3
"""carina's renderer's peer, timed on the same mesh and rays: Embree through Open3D's RaycastingScene
(open3d-cpu). Called by `carina-bench render`; run by hand:

    python3 bench/render_peers.py WORK_DIR POSES REACH_MM

WORK_DIR holds mesh.ply, rays.f32 (per pixel: origin and unit direction, float32, for 128² then 256² images of
POSES poses) and carina_hits.f32 (carina's distance along each ray, 0 where none). Installs open3d-cpu with pip
into bench/.venv on first use. Prints one JSON object: milliseconds per frame at each size, and how far the two
renderers' hits lie apart.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peers  # noqa: E402

RUNS = int(os.environ.get("CARINA_BENCH_RUNS", "3"))


def main():
    peers.ensure(["open3d", "numpy"], ["open3d-cpu", "numpy"])
    import numpy as np
    import open3d as o3d

    work, poses, reach = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    mesh = o3d.io.read_triangle_mesh(os.path.join(work, "mesh.ply"))
    t0 = time.perf_counter()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    rays = np.fromfile(os.path.join(work, "rays.f32"), dtype=np.float32).reshape(-1, 6)
    carina = np.fromfile(os.path.join(work, "carina_hits.f32"), dtype=np.float32)
    # The first cast builds Embree's hierarchy: count it as the build.
    scene.cast_rays(o3d.core.Tensor(rays[:1]))
    build_s = time.perf_counter() - t0
    out = {"build_s": build_s, "threads": os.cpu_count(), "sizes": {}}
    start = 0
    for size in (128, 256):
        count = poses * size * size
        frames = [o3d.core.Tensor(rays[start + p * size * size:start + (p + 1) * size * size])
                  for p in range(poses)]
        hits = None
        best = float("inf")
        for round in range(RUNS + 1):
            t0 = time.perf_counter()
            hits = [scene.cast_rays(frame) for frame in frames]
            elapsed = time.perf_counter() - t0
            if round > 0:
                best = min(best, elapsed)
        t_hit = np.concatenate([h["t_hit"].numpy() for h in hits])
        t_hit = np.where(t_hit <= reach, t_hit, 0.0)
        ours = carina[start:start + count]
        both = (t_hit > 0) & (ours > 0)
        differ = np.abs(t_hit[both] - ours[both])
        out["sizes"][str(size)] = {
            "ms_per_frame": 1e3 * best / poses,
            "pixels_seen_fraction": float(np.mean(t_hit > 0)),
            "seen_by_one_only": int(np.sum((t_hit > 0) != (ours > 0))),
            "hit_distance_difference_mm": {
                "median": float(np.median(differ)) if differ.size else None,
                "p99": float(np.percentile(differ, 99)) if differ.size else None,
            },
        }
        start += count
    print(json.dumps(out))


if __name__ == "__main__":
    main()
