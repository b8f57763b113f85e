#!/usr/bin/env python3
"""Builds the workspace's test binaries once, then runs them two at a time.

`cargo test` runs its binaries one after another. Many of carina's spend much of their time waiting (on a server
they started, on ffmpeg, on PostgreSQL, on one long single-threaded stage), so a second lane keeps both cores
busy. Each binary runs as cargo would run it: from its package's directory, with the package's variables set.
The slowest binaries start first so that no long one is left running alone at the end; a binary's output is
printed whole when it ends, with its time, and the run fails if any binary fails.

Usage: run_test_binaries.py [LANES] (default 2, or CARINA_TEST_LANES).
"""

import json
import os
import subprocess
import sys
import threading
import time

# The slowest binaries (a few minutes each on two cores), started first; the rest follow by name.
SLOW_FIRST = [
    "camera_tracking",
    "api",
    "pq_space",
    "registration_modes",
    "dynamics_cli",
    "track_cli",
    "cancellation",
    "demo",
]


def test_binaries():
    """Builds every test target of the workspace and lists (name, package, directory, executable)."""
    build = subprocess.run(
        [
            "cargo",
            "test",
            "--workspace",
            "--all-targets",
            "--no-run",
            "--message-format=json-render-diagnostics",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    if build.returncode != 0:
        sys.exit(build.returncode)
    packages = json.loads(
        subprocess.run(
            ["cargo", "metadata", "--format-version=1", "--no-deps"],
            stdout=subprocess.PIPE,
            text=True,
            check=True,
        ).stdout
    )["packages"]
    by_id = {p["id"]: p for p in packages}
    binaries = []
    for line in build.stdout.splitlines():
        message = json.loads(line)
        if message.get("reason") != "compiler-artifact":
            continue
        if not message["profile"]["test"] or not message.get("executable"):
            continue
        package = by_id[message["package_id"]]
        directory = os.path.dirname(package["manifest_path"])
        kind = message["target"]["kind"][0]
        name = message["target"]["name"]
        label = f"{package['name']} {kind} {name}"
        binaries.append((name, label, package, directory, message["executable"]))

    def order(binary):
        name = binary[0]
        rank = SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)
        return (rank, binary[1])

    return sorted(binaries, key=order)


def main():
    lanes = int(sys.argv[1] if len(sys.argv) > 1 else os.environ.get("CARINA_TEST_LANES", "2"))
    binaries = test_binaries()
    queue = list(binaries)
    lock = threading.Lock()
    results = []
    started = time.monotonic()

    def lane():
        while True:
            with lock:
                if not queue:
                    return
                name, label, package, directory, executable = queue.pop(0)
            env = dict(os.environ)
            env["CARGO_MANIFEST_DIR"] = directory
            env["CARGO_PKG_NAME"] = package["name"]
            env["CARGO_PKG_VERSION"] = package["version"]
            begun = time.monotonic()
            run = subprocess.run(
                [executable],
                cwd=directory,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                errors="replace",
            )
            seconds = time.monotonic() - begun
            with lock:
                print(f"\n==== {label} ({seconds:.1f} s, exit {run.returncode})", flush=True)
                print(run.stdout, end="", flush=True)
                results.append((label, seconds, run.returncode))

    threads = [threading.Thread(target=lane) for _ in range(max(1, lanes))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()

    print(f"\n==== {len(results)} test binaries in {time.monotonic() - started:.0f} s on {lanes} lanes")
    for label, seconds, code in sorted(results, key=lambda r: -r[1]):
        print(f"{seconds:8.1f} s  {'ok    ' if code == 0 else 'FAILED'}  {label}")
    failed = [label for label, _, code in results if code != 0]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
