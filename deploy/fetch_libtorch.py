#!/usr/bin/env python3
"""Lays out a libtorch 2.11.0 directory (include/, lib/, version.py) from PyPI wheels.

The image build uses it instead of pip, so the build stage needs only python3's standard
library: it reads PyPI's JSON API, downloads the Linux x86_64 wheels, checks each against the
sha256 PyPI publishes and extracts only what linking and running warpzone need.

Flavours:
  cpu   libtorch_cpu, libc10, libgomp and the two small CUDA runtime libraries that
        libtorch_cpu names as dependencies (libcudart, libcupti); no libtorch_cuda, so the
        binary built against it is CPU-only and the image stays near 0.5 GB of libraries.
  cuda  everything: libtorch_cuda and every nvidia-* wheel torch pins for Linux x86_64
        (about 4 GB); libraries are flattened into lib/ and found through LD_LIBRARY_PATH.

Usage: fetch_libtorch.py --flavour cpu|cuda --out /opt/libtorch [--index https://pypi.org]
"""

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import urllib.parse
import urllib.request
import zipfile

TORCH = "2.11.0"
CPU_LIBS = {"libtorch_cpu.so", "libtorch.so", "libc10.so", "libgomp.so.1", "libshm.so"}
# The CUDA wheels torch 2.11.0 resolves to on Linux x86_64 (through its cuda-toolkit
# requirement, which only pip can resolve); pinned here because torch is pinned.
NVIDIA = {
    "nvidia-cuda-runtime": "13.0.96",
    "nvidia-cuda-cupti": "13.0.85",
    "nvidia-cublas": "13.1.0.3",
    "nvidia-cuda-nvrtc": "13.0.88",
    "nvidia-cudnn-cu13": "9.19.0.56",
    "nvidia-cufft": "12.0.0.61",
    "nvidia-cufile": "1.15.1.6",
    "nvidia-curand": "10.4.0.35",
    "nvidia-cusolver": "12.0.4.66",
    "nvidia-cusparse": "12.6.3.3",
    "nvidia-cusparselt-cu13": "0.8.0",
    "nvidia-nccl-cu13": "2.28.9",
    "nvidia-nvjitlink": "13.0.88",
    "nvidia-nvshmem-cu13": "3.4.5",
    "nvidia-nvtx": "13.0.85",
}
# libtorch_cpu names these two as dependencies even on a CPU-only machine.
CPU_NVIDIA = {"nvidia-cuda-runtime": "libcudart.so", "nvidia-cuda-cupti": "libcupti.so"}


def die(msg):
    print(f"fetch_libtorch: error: {msg}", file=sys.stderr)
    sys.exit(1)


def release_files(index, name, version):
    """The files of one release, from the project's JSON page (its per-version page is not
    served by every mirror)."""
    url = f"{index}/pypi/{name}/json"
    try:
        with urllib.request.urlopen(url, timeout=60) as r:
            meta = json.load(r)
    except Exception as e:  # noqa: BLE001 - any failure here has the same fix
        die(f"cannot read {url}: {e} (check the network or pass --index)")
    files = meta.get("releases", {}).get(version)
    if not files:
        die(f"{name} {version} is not on {index}")
    # Mirrors may give file URLs relative to the page.
    for f in files:
        f["url"] = urllib.parse.urljoin(url, f["url"])
    return files


def pick_wheel(files, name):
    wheels = [
        f
        for f in files
        if f["filename"].endswith(".whl") and "manylinux" in f["filename"] and "x86_64" in f["filename"]
    ]
    if not wheels:
        die(f"{name} has no Linux x86_64 wheel on the index")
    # Any CPython tag carries the same shared libraries; prefer a regular (not free-threaded)
    # build and then the newest tag, for a stable pick.
    def rank(f):
        abi = f["filename"].split("-")[3] if f["filename"].count("-") >= 4 else ""
        return (not abi.endswith("t"), f["filename"])

    return max(wheels, key=rank)


def download(f, dest_dir):
    path = os.path.join(dest_dir, f["filename"])
    print(f"fetch_libtorch: {f['filename']} ({f['size'] / 1e6:.0f} MB)", flush=True)
    h = hashlib.sha256()
    with urllib.request.urlopen(f["url"], timeout=600) as r, open(path, "wb") as out:
        while True:
            b = r.read(1 << 20)
            if not b:
                break
            h.update(b)
            out.write(b)
    if h.hexdigest() != f["digests"]["sha256"]:
        die(f"{f['filename']}: sha256 {h.hexdigest()} is not the index's {f['digests']['sha256']}")
    return path


def extract(wheel, want, out_dir):
    """Extracts the members `want(name)` maps to a relative destination."""
    n = 0
    with zipfile.ZipFile(wheel) as z:
        for info in z.infolist():
            dest = want(info.filename)
            if dest is None or info.is_dir():
                continue
            target = os.path.join(out_dir, dest)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            with z.open(info) as src, open(target, "wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
            n += 1
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flavour", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--out", required=True)
    ap.add_argument("--index", default="https://pypi.org")
    a = ap.parse_args()

    out = a.out
    os.makedirs(os.path.join(out, "lib"), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="libtorch-")
    try:
        wheel = download(pick_wheel(release_files(a.index, "torch", TORCH), "torch"), tmp)

        def torch_member(name):
            if name.startswith("torch/include/"):
                return name[len("torch/") :]
            if name == "torch/version.py":
                return "version.py"
            if name.startswith("torch/lib/") and name.count("/") == 2:
                base = name.rsplit("/", 1)[1]
                if base in CPU_LIBS or (
                    a.flavour == "cuda" and ".so" in base and base != "libtorch_python.so"
                ):
                    return "lib/" + base
            return None

        print(f"fetch_libtorch: extracted {extract(wheel, torch_member, out)} files from torch", flush=True)
        os.remove(wheel)

        for name, version in NVIDIA.items():
            if a.flavour == "cpu" and name not in CPU_NVIDIA:
                continue
            prefix = CPU_NVIDIA.get(name)
            wheel = download(pick_wheel(release_files(a.index, name, version), name), tmp)

            def lib_member(member, prefix=prefix):
                base = member.rsplit("/", 1)[-1]
                if "/lib/" not in member or ".so" not in base:
                    return None
                if prefix is not None and a.flavour == "cpu" and not base.startswith(prefix):
                    return None
                return "lib/" + base

            extract(wheel, lib_member, out)
            os.remove(wheel)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    missing = [f for f in ("lib/libtorch_cpu.so", "lib/libc10.so", "include/torch") if not os.path.exists(os.path.join(out, f))]
    if missing:
        die(f"the torch {TORCH} wheel did not provide {', '.join(missing)}")
    print(f"fetch_libtorch: libtorch {TORCH} ({a.flavour}) ready at {out}")


if __name__ == "__main__":
    main()
