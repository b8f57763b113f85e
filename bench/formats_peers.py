#!/usr/bin/env python3
"""SimpleITK's DICOM series reading, timed on the series `carina-bench formats` wrote:

    python3 bench/formats_peers.py SERIES_FOLDER

ReadImage alone, and with GetGDCMSeriesFileNames (which groups and orders the files, as carina's reader does);
the median of three runs each. Installs SimpleITK with pip into bench/.venv on first use. Prints one JSON object.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peers  # noqa: E402


def main():
    peers.ensure(["SimpleITK"], ["SimpleITK"])
    import SimpleITK as sitk

    folder = sys.argv[1]
    reader = sitk.ImageSeriesReader()
    reader.GetGDCMSeriesFileNames(folder)
    read, whole = [], []
    size = None
    for _ in range(3):
        t0 = time.perf_counter()
        names = reader.GetGDCMSeriesFileNames(folder)
        t = time.perf_counter()
        image = sitk.ReadImage(names)
        t1 = time.perf_counter()
        read.append(t1 - t)
        whole.append(t1 - t0)
        size = image.GetSize()
    print(json.dumps({
        "simpleitk": sitk.Version.VersionString(),
        "read_image_s": sorted(read)[1],
        "with_discovery_s": sorted(whole)[1],
        "size": list(size),
    }))


if __name__ == "__main__":
    main()
