#!/usr/bin/env python3
"""The peers of carina's airway stages, timed on the same inputs: scikit-image's flood, skeletonize (Lee's
method in 3-D) and marching_cubes (Lewiner), and VTK's flying edges. Called by `carina-bench airway`; run by hand:

    python3 bench/airway_peers.py CT.nii.gz MASK.nii.gz SEED_I SEED_J SEED_K THRESHOLD_HU

Installs the peers with pip into a virtual environment (bench/.venv) on first use. Prints one JSON object.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peers  # noqa: E402


def ensure_peers():
    peers.ensure(["skimage", "vtk", "nibabel", "numpy"], ["scikit-image", "vtk", "nibabel", "numpy"])


RUNS = int(os.environ.get("CARINA_BENCH_RUNS", "3"))


def best_of(runs, fn):
    # One untimed run first, as carina's side does: the first run pays for memory not touched yet.
    fn()
    times = []
    result = None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main():
    ensure_peers()
    import nibabel
    import numpy as np
    import skimage
    import vtk
    from skimage.measure import marching_cubes
    from skimage.morphology import skeletonize
    from skimage.segmentation import flood
    from vtk.util import numpy_support

    ct_path, mask_path, si, sj, sk, threshold = sys.argv[1:7]
    ct = np.asanyarray(nibabel.load(ct_path).dataobj)
    mask = np.asanyarray(nibabel.load(mask_path).dataobj) > 0
    seed = (int(si), int(sj), int(sk))
    out = {"versions": {"scikit-image": skimage.__version__, "vtk": vtk.vtkVersion.GetVTKVersion(), "numpy": np.__version__},
           "shape": list(ct.shape), "mask_voxels": int(mask.sum())}

    # Flood from the same seed at the same air threshold carina starts from (one flood; carina steps the threshold
    # and checks for leaks, so it does more). With face neighbours only (connectivity=1), as carina grows, so that
    # both flood the same voxels; scikit-image's default (every neighbour of the 3 × 3 × 3 cube) reaches more
    # voxels through diagonal gaps and is slower, and is timed too for reference.
    out["flood_s"], grown = best_of(RUNS, lambda: flood(ct < float(threshold), seed, connectivity=1))
    out["flood_voxels"] = int(grown.sum())
    out["flood_26_s"], grown = best_of(RUNS, lambda: flood(ct < float(threshold), seed))
    out["flood_26_voxels"] = int(grown.sum())
    out["skeletonize_s"], skeleton = best_of(RUNS, lambda: skeletonize(mask))
    out["skeleton_voxels"] = int(skeleton.sum())
    field = mask.astype(np.float32)
    out["marching_cubes_s"], (verts, faces, _, _) = best_of(RUNS, lambda: marching_cubes(field, 0.5))
    out["marching_cubes_triangles"] = int(len(faces))

    image = vtk.vtkImageData()
    image.SetDimensions(*field.shape)
    image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(field.ravel(order="F"), deep=True))
    def flying_edges():
        fe = vtk.vtkFlyingEdges3D()
        fe.SetInputData(image)
        fe.SetValue(0, 0.5)
        fe.ComputeNormalsOff()
        fe.Update()
        return fe.GetOutput().GetNumberOfCells()
    out["flying_edges_s"], cells = best_of(RUNS, flying_edges)
    out["flying_edges_triangles"] = int(cells)
    out["ct_to_mesh_and_skeleton_s"] = out["flood_s"] + out["skeletonize_s"] + out["marching_cubes_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
