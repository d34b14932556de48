"""Reads fuzzed files in a child process, for tests/test_fuzz_readers.py (not a test module).

Run as ``python tests/fuzz_worker.py MANIFEST RESULTS [TIMEOUT [MEMORY]]``: MANIFEST is a JSON
list of ``{"case": i, "format": name, "path": p}``. For each case the worker appends one JSON
line ``{"start": i}`` to RESULTS before reading (native decoders print to stdout, so the
results go to their own file), then ``{"case": i, "outcome": "read" | "error" | "bad",
"detail": ...}``:

- ``read``: the reader returned data that passes the format's sanity check;
- ``error``: the reader raised ``InvlightError`` with a one-line message naming the file;
- ``bad``: anything else (another exception, a failed sanity check, a message that does not
  name the file, a MemoryError).

The process caps its address space (``RLIMIT_AS``: what it uses after the imports plus
``--memory`` GiB, so a multi-GB allocation fails instead of swapping) and arms a per-case
timer whose signal (SIGALRM, default action) ends the process: a native crash or a hang shows
to the parent as a process that ended after ``{"start": i}`` without the case's result.
"""

from __future__ import annotations

import json
import math
import resource
import signal
import sys
import traceback
from pathlib import Path

import numpy as np

# The selftest cases need no invlight (importing it, JAX included, takes seconds): the
# readers are imported once a case of a real format comes (see _load_invlight).
InvlightError = None


def _load_invlight() -> None:
    global InvlightError, PinholeCamera, image_size, read_cameras, read_coefficients
    global read_depth_map, read_image_with_info, read_mask, read_normal_map
    from invlight.cameras import PinholeCamera
    from invlight.errors import InvlightError
    from invlight.io import (image_size, read_cameras, read_coefficients, read_depth_map,
                             read_image_with_info, read_mask, read_normal_map)

IMAGE_KINDS = {"exr", "hdr", "pfm", "png", "jpeg", "tiff"}


def _image(path: Path, kind: str):
    image, info = read_image_with_info(path, kind=kind)
    if image.dtype != np.float32 or image.ndim != 3 or image.shape[-1] != 3:
        return f"image {image.dtype} {image.shape}"
    if not np.isfinite(image).all():
        return "non-finite values without allow_nonfinite"
    if info.saturated is not None and info.saturated.shape != image.shape[:2]:
        return f"saturated mask {info.saturated.shape} for image {image.shape}"
    width, height = image_size(path, kind=kind)
    if (width, height) != (image.shape[1], image.shape[0]):
        return f"image_size {(width, height)} but the decoded image is {image.shape}"
    return None


def _normals(path: Path, kind: str):
    normals = read_normal_map(path)
    if normals.dtype != np.float32 or normals.ndim not in (3, 4) or normals.shape[-1] != 3:
        return f"normals {normals.dtype} {normals.shape}"
    return None


def _mask(path: Path, kind: str):
    mask = read_mask(path)  # a NaN in a numeric mask is refused, not taken as "used"
    if mask.dtype != bool or mask.ndim not in (2, 3):
        return f"mask {mask.dtype} {mask.shape}"
    return None


def _coefficients(path: Path, kind: str):
    coeffs, document = read_coefficients(path, with_document=True)
    rows = coeffs.shape[0]
    if coeffs.dtype != np.float64 or coeffs.shape[1:] != (3,) or math.isqrt(rows) ** 2 != rows:
        return f"coefficients {coeffs.dtype} {coeffs.shape}"
    if not np.isfinite(coeffs).all() or not isinstance(document, dict):
        return "non-finite coefficients or no document"
    return None


def _depth(path: Path, kind: str):
    depth = read_depth_map(path)
    if depth.dtype != np.float32 or depth.ndim not in (2, 3):
        return f"depth {depth.dtype} {depth.shape}"
    return None  # NaN and Inf mark holes (documented)


def _cameras(path: Path, kind: str):
    cameras = read_cameras(path)
    if not cameras:
        return "no cameras and no error"
    for name, camera in cameras:
        if not isinstance(camera, PinholeCamera) or not (name is None or isinstance(name, str)):
            return f"entry {type(name).__name__}, {type(camera).__name__}"
        values = [camera.fx, camera.fy, camera.cx, camera.cy, *np.ravel(camera.R),
                  *np.ravel(camera.t), *np.ravel(camera.distortion)]
        if not np.all(np.isfinite(values)):
            return f"non-finite camera values {values}"
        if not (isinstance(camera.width, int) and isinstance(camera.height, int)
                and camera.width >= 1 and camera.height >= 1):
            return f"camera size {camera.width!r} × {camera.height!r}"
    return None


def _selftest(path: Path, kind: str):
    """Cases that must fail, to show the harness sees each kind of failure."""
    if kind == "selftest-allocate":
        np.ones(2**31, np.float32)  # 8 GiB: beyond the address-space cap
    elif kind == "selftest-hang":
        while True:
            pass
    elif kind == "selftest-crash":
        import os

        os.abort()
    elif kind == "selftest-other-error":
        raise KeyError("not an InvlightError")
    return None


READERS = {
    **{name: _selftest for name in ("selftest-allocate", "selftest-hang", "selftest-crash",
                                     "selftest-other-error", "selftest-read")},
    **{kind: _image for kind in IMAGE_KINDS},
    "normals-npy": _normals, "normals-exr": _normals,
    "mask-npy": _mask, "mask-png": _mask,
    "coefficients-json": _coefficients, "coefficients-npy": _coefficients,
    "depth-npy": _depth, "depth-exr": _depth,
    "colmap-text": _cameras, "colmap-binary": _cameras, "transforms": _cameras,
    "opencv-yaml": _cameras, "opencv-xml": _cameras, "opencv-json": _cameras,
    "opencv-npz": _cameras,
}


def run_case(format_name: str, path: Path) -> tuple[str, str]:
    if InvlightError is None and not format_name.startswith("selftest-"):
        _load_invlight()
    try:
        problem = READERS[format_name](path, format_name)
    except BaseException as error:  # noqa: BLE001 - anything else is what the fuzzer looks for
        if InvlightError is None or not isinstance(error, InvlightError):
            frames = traceback.extract_tb(error.__traceback__)
            where = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else "?"
            return "bad", f"{type(error).__name__} at {where}: {str(error)[:300]}"
        message = str(error)
        if "\n" in message or str(path) not in message:
            return "bad", f"InvlightError not naming the file on one line: {message[:300]!r}"
        return "error", message[:300]
    return ("bad", problem) if problem else ("read", "")


def _address_space() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def main(argv) -> None:
    manifest = json.loads(Path(argv[1]).read_text())
    results = open(argv[2], "a", encoding="utf-8")
    timeout = float(argv[3]) if len(argv) > 3 else 5.0
    memory = float(argv[4]) if len(argv) > 4 else 2.0
    if any(not entry["format"].startswith("selftest-") for entry in manifest):
        _load_invlight()
        import cv2  # noqa: F401 - loaded before the cap, as the readers would load them
        import OpenEXR  # noqa: F401
        import PIL.Image  # noqa: F401
        import tifffile  # noqa: F401
    cap = _address_space() + int(memory * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    for entry in manifest:
        print(json.dumps({"start": entry["case"]}), file=results, flush=True)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        outcome, detail = run_case(entry["format"], Path(entry["path"]))
        signal.setitimer(signal.ITIMER_REAL, 0)
        print(json.dumps({"case": entry["case"], "outcome": outcome, "detail": detail}),
              file=results, flush=True)


if __name__ == "__main__":
    main(sys.argv)
