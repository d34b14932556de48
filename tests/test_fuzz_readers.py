"""Seeded mutation fuzzing of every reader: each damaged file reads sanely or raises InvlightError.

Small valid files of every format (written by invlight's own writers, OpenCV and numpy) are
mutated with a fixed seed: truncations, byte and bit flips, header edits (numbers in text
headers and integers in binary ones replaced by 0, -1, huge values), and splices (chunks of the
same or another seed file inserted, deleted or duplicated). Each case must either read (and
pass the format's sanity check: dtype, shape, finite where the format promises it, the header
size agreeing with the decoded size) or raise :class:`InvlightError` with one line naming the
file. Anything else fails the test: another exception, a crash of a native decoder, a hang
(per-case timer) or an allocation of gigabytes (the worker's address space is capped).

The cases run in one child process (tests/fuzz_worker.py), restarted after a case that kills
it, so a crash or a hang is a failure naming the format and the case, never a dead pytest.
``INVLIGHT_FUZZ_CASES`` sets the number of cases per format (default 200) and
``INVLIGHT_FUZZ_SEED`` the seed, for longer runs by hand (``INVLIGHT_FUZZ_REPORT=file.json``
writes every failing case there; the case files stay in pytest's temporary folder).
"""

from __future__ import annotations

import json
import os
import random
import re
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from invlight.cameras import PinholeCamera
from invlight.io import (write_cameras, write_coefficients, write_exr, write_hdr, write_npy,
                         write_pfm, write_png)

pytestmark = pytest.mark.slow

WORKER = Path(__file__).resolve().parent / "fuzz_worker.py"
CASES = int(os.environ.get("INVLIGHT_FUZZ_CASES", "200"))
SEED = int(os.environ.get("INVLIGHT_FUZZ_SEED", "20260101"))
CASE_TIMEOUT = 10.0  # seconds per case before the worker is ended as hung
MEMORY_GIB = 2.0  # address space the worker may add after its imports

# Values a header edit writes: zero, negative, the limits of 32/64-bit integers, huge claims.
TEXT_NUMBERS = [b"0", b"-1", b"1", b"300000", b"99999999999", b"4294967296", b"1e308", b"nan",
                b"-0", b"2147483648", b"1" * 60]
BINARY_INTEGERS = [0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 300000, 65535, 0x10000]


# ---- seed files


def _camera(index: int = 0) -> PinholeCamera:
    return PinholeCamera.look_at((3.0 + index, 1.0, 1.0), width=8, height=6, fx=7.0, fy=7.5,
                                 k1=0.01)


def _seeds(folder: Path) -> dict[str, list[Path]]:
    """Small valid files of every format, two or three per format (various layouts)."""
    rng = np.random.default_rng(1)
    image = rng.uniform(0.05, 0.9, (6, 16, 3)).astype(np.float32)
    normals = rng.normal(size=(4, 5, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    seeds: dict[str, list[Path]] = {}

    def add(kind: str, name: str, writer) -> None:
        path = folder / kind / name
        path.parent.mkdir(parents=True, exist_ok=True)
        writer(path)
        seeds.setdefault(kind, []).append(path)

    add("exr", "zip.exr", lambda p: write_exr(p, image))
    add("exr", "half_rgba_none.exr", lambda p: write_exr(
        p, np.concatenate([image, image[..., :1]], -1), half=True, header={"compression": "none"}))
    add("exr", "piz_latlong.exr", lambda p: write_exr(
        p, image[:4, :8], header={"compression": "piz", "envmap": "latlong"}))
    add("hdr", "rle.hdr", lambda p: write_hdr(p, image))
    add("hdr", "flat.hdr", lambda p: write_hdr(p, image[:3, :5], rle=False))
    add("pfm", "colour.pfm", lambda p: write_pfm(p, image[:3, :4]))
    add("pfm", "grey_big_endian.pfm", lambda p: write_pfm(p, image[:3, :4, 0], byte_order="big"))
    add("png", "rgb8.png", lambda p: write_png(p, image[:4, :6]))
    add("png", "rgba16.png", lambda p: write_png(
        p, np.concatenate([image[:3, :5], image[:3, :5, :1]], -1), bit_depth=16))
    add("png", "grey8.png", lambda p: write_png(p, image[:4, :4, 0]))
    codes = (image[:8, :8] * 255).astype(np.uint8)
    add("jpeg", "colour.jpg", lambda p: p.write_bytes(cv2.imencode(".jpg", codes)[1].tobytes()))
    add("jpeg", "progressive.jpg", lambda p: p.write_bytes(cv2.imencode(
        ".jpg", codes[:, :, 0], [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()))
    add("tiff", "rgb16.tif", lambda p: cv2.imwrite(str(p), (image[:3, :4] * 65535).astype(np.uint16)))
    add("tiff", "float.tif", lambda p: cv2.imwrite(str(p), image[:3, :4]))
    add("normals-npy", "normals.npy", lambda p: write_npy(p, normals))
    add("normals-npy", "stack.npy", lambda p: write_npy(p, np.stack([normals, -normals])))
    add("normals-exr", "normals.exr", lambda p: write_exr(p, normals))
    add("mask-npy", "mask.npy", lambda p: write_npy(p, normals[..., 0] > 0))
    add("mask-npy", "mask_uint8.npy", lambda p: write_npy(p, (normals[..., 0] > 0).astype(np.uint8)))
    add("mask-png", "mask.png", lambda p: write_png(p, (normals[..., 0] > 0).astype(np.float32),
                                                    encoding="linear"))
    coefficients = rng.normal(size=(9, 3))
    add("coefficients-json", "coeffs.json", lambda p: write_coefficients(
        p, coefficients, frame="rh01", metadata={"source": "fuzz", "fit": {"rms": [0.1, 0.2]}}))
    add("coefficients-json", "order3.json", lambda p: write_coefficients(p, rng.normal(size=(16, 3))))
    add("coefficients-npy", "coeffs.npy", lambda p: write_coefficients(p, coefficients))
    add("depth-npy", "depth.npy", lambda p: write_npy(p, rng.uniform(1, 2, (4, 5))))
    add("depth-exr", "depth.exr", lambda p: write_exr(p, rng.uniform(1, 2, (4, 5))))
    cameras = [("a.png", _camera(0)), ("sub/b.png", _camera(1))]
    add("colmap-text", "model", lambda p: write_cameras(p, cameras, format="colmap-text"))
    add("colmap-binary", "model", lambda p: write_cameras(p, cameras, format="colmap-binary"))
    add("transforms", "transforms.json", lambda p: write_cameras(p, cameras, format="transforms"))
    add("opencv-yaml", "calibration.yaml", lambda p: write_cameras(p, cameras[:1], format="opencv"))
    add("opencv-xml", "calibration.xml", lambda p: write_cameras(p, cameras[:1], format="opencv"))
    camera = _camera()
    plain = {"K": camera.opencv_camera_matrix().tolist(), "dist": camera.distortion.tolist(),
             "width": 8, "height": 6, "R": camera.R.tolist(), "t": camera.t.tolist()}
    add("opencv-json", "calibration.json", lambda p: p.write_text(json.dumps(plain)))
    add("opencv-npz", "calibration.npz", lambda p: np.savez(p, **{k: np.asarray(v) for k, v in plain.items()}))
    return seeds


# ---- mutations


def _text_header_edit(rng: random.Random, data: bytes) -> bytes:
    numbers = list(re.finditer(rb"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", data[:4096]))
    if not numbers:
        return _byte_flips(rng, data)
    match = rng.choice(numbers)
    return data[:match.start()] + rng.choice(TEXT_NUMBERS) + data[match.end():]


def _binary_header_edit(rng: random.Random, data: bytes) -> bytes:
    if len(data) < 4:
        return data
    offset = rng.randrange(0, max(1, min(len(data), 128) - 3))
    value = rng.choice(BINARY_INTEGERS)
    packed = struct.pack(rng.choice(["<I", ">I"]), value)
    return data[:offset] + packed + data[offset + 4:]


def _byte_flips(rng: random.Random, data: bytes) -> bytes:
    if not data:
        return data
    array = bytearray(data)
    # Mostly near the start, where the headers are.
    for _ in range(rng.randint(1, 6)):
        limit = len(array) if rng.random() < 0.4 else min(len(array), 64)
        position = rng.randrange(limit)
        if rng.random() < 0.5:
            array[position] ^= 1 << rng.randrange(8)
        else:
            array[position] = rng.randrange(256)
    return bytes(array)


def _truncation(rng: random.Random, data: bytes) -> bytes:
    if rng.random() < 0.5:
        return data[:rng.randrange(0, min(len(data), 80) + 1)]
    return data[:rng.randrange(0, len(data) + 1)]


def _splice(rng: random.Random, data: bytes, other: bytes) -> bytes:
    start = rng.randrange(len(data) + 1)
    choice = rng.random()
    if choice < 0.4:  # insert a chunk of another seed (or of this one)
        a = rng.randrange(len(other) + 1)
        b = min(len(other), a + rng.randint(1, 64))
        return data[:start] + other[a:b] + data[start:]
    if choice < 0.7:  # delete a chunk
        return data[:start] + data[start + rng.randint(1, 32):]
    # the head of this file on the tail of the other
    return data[:start] + other[rng.randrange(len(other) + 1):]


def _fix_png_crcs(data: bytes) -> bytes:
    """Recompute every chunk's CRC, so that a mutation reaches libpng's decoding past the checks."""
    array = bytearray(data)
    offset = 8
    while offset + 12 <= len(array):
        (length,) = struct.unpack_from(">I", array, offset)
        end = offset + 8 + length
        if end + 4 > len(array):
            break
        struct.pack_into(">I", array, end, zlib.crc32(bytes(array[offset + 4:end])))
        offset = end + 4
    return bytes(array)


TEXT_FORMATS = {"hdr", "pfm", "coefficients-json", "colmap-text", "transforms", "opencv-yaml",
                "opencv-xml", "opencv-json"}


def _mutate(rng: random.Random, format_name: str, data: bytes, other: bytes) -> tuple[str, bytes]:
    kind, mutated = _mutation(rng, format_name, data, other)
    if format_name in ("png", "mask-png") and rng.random() < 0.7:
        return kind + " (CRCs fixed)", _fix_png_crcs(mutated)
    return kind, mutated


def _mutation(rng: random.Random, format_name: str, data: bytes, other: bytes) -> tuple[str, bytes]:
    kind = rng.choice(["truncate", "flip", "header", "header", "splice"])
    if kind == "truncate":
        return kind, _truncation(rng, data)
    if kind == "flip":
        return kind, _byte_flips(rng, data)
    if kind == "splice":
        return kind, _splice(rng, data, other)
    text = format_name in TEXT_FORMATS
    edit = _text_header_edit if text and rng.random() < 0.8 else _binary_header_edit
    return kind, edit(rng, data)


def _make_cases(folder: Path, seeds: dict[str, list[Path]], count: int, seed: int) -> list[dict]:
    cases = []
    for format_name, paths in sorted(seeds.items()):
        rng = random.Random(f"{seed}:{format_name}")
        for index in range(count):
            source = rng.choice(paths)
            case_folder = folder / f"{format_name}-{index:04d}"
            if source.is_dir():  # a COLMAP model: mutate one of its files
                case_folder.mkdir()
                files = sorted(source.iterdir())
                target = rng.choice([f for f in files if not f.name.startswith("points3D")])
                for file in files:
                    data = file.read_bytes()
                    if file == target:
                        other = rng.choice(files).read_bytes()
                        kind, data = _mutate(rng, format_name, data, other)
                    (case_folder / file.name).write_bytes(data)
                path = case_folder
                what = f"{kind} of {target.name}"
            else:
                case_folder.mkdir()
                other = rng.choice(paths).read_bytes()
                kind, data = _mutate(rng, format_name, source.read_bytes(), other)
                path = case_folder / source.name
                path.write_bytes(data)
                what = f"{kind} of {source.name}"
            cases.append({"case": len(cases), "format": format_name, "path": str(path),
                          "mutation": what})
    return cases


def _run_worker(cases: list[dict], folder: Path, *, timeout: float = CASE_TIMEOUT
                ) -> dict[int, tuple[str, str]]:
    """Outcome of every case; a case that ends the worker is recorded as a crash or hang."""
    results: dict[int, tuple[str, str]] = {}
    remaining = list(cases)
    restarts = 0
    while remaining:
        manifest = folder / f"manifest-{restarts}.json"
        manifest.write_text(json.dumps(remaining))
        output = folder / f"results-{restarts}.jsonl"
        process = subprocess.run(
            [sys.executable, str(WORKER), str(manifest), str(output), str(timeout),
             str(MEMORY_GIB)], capture_output=True, text=True, timeout=600, env=os.environ)
        started = None
        lines = output.read_text().splitlines() if output.exists() else []
        for line in lines:
            record = json.loads(line)
            if "start" in record:
                started = record["start"]
            else:
                results[record["case"]] = (record["outcome"], record["detail"])
                started = None
        if process.returncode == 0:
            break
        if started is None:  # died outside a case: report it on the first case left
            started = next(case["case"] for case in remaining if case["case"] not in results)
        signal = -process.returncode
        reason = "hang (per-case timer)" if signal == 14 else f"crash (exit {process.returncode})"
        results[started] = ("bad", f"{reason}; stderr: {process.stderr.strip()[-300:]}")
        remaining = [case for case in remaining if case["case"] not in results]
        restarts += 1
        if restarts > 20:
            for case in remaining:
                results[case["case"]] = ("bad", "not run: the worker died 20 times")
            break
    return results


@pytest.fixture(scope="module")
def fuzz_results(tmp_path_factory, shared_data_if_present):
    folder = tmp_path_factory.mktemp("fuzz")
    seeds = _seeds(folder / "seeds")
    (folder / "cases").mkdir()
    cases = _make_cases(folder / "cases", seeds, CASES, SEED)
    # OpenEXR's damaged corpus runs in the same worker (one start, one JAX import), when present:
    # so every test of these results reads ../shared/data, and carries its marker.
    damaged = sorted((shared_data_if_present / "damaged").iterdir()) if shared_data_if_present else []
    cases += [{"case": len(cases) + index, "format": "exr", "path": str(path),
               "mutation": "damaged corpus"} for index, path in enumerate(damaged)]
    start = time.perf_counter()
    results = _run_worker(cases, folder)
    elapsed = time.perf_counter() - start
    summary: dict[str, dict[str, int]] = {}
    for case in cases:
        outcome = results.get(case["case"], ("bad", "no result"))[0]
        name = "damaged" if case["mutation"] == "damaged corpus" else case["format"]
        summary.setdefault(name, {"read": 0, "error": 0, "bad": 0})[outcome] += 1
    print(f"fuzz: {len(cases)} cases in {elapsed:.1f} s: {summary}")
    report = os.environ.get("INVLIGHT_FUZZ_REPORT")
    if report:  # every failing case, for a long run by hand
        Path(report).write_text(json.dumps(
            [dict(case, detail=results.get(case["case"], ("bad", "no result"))[1]) for case in cases
             if results.get(case["case"], ("bad",))[0] == "bad"], indent=1))
    return cases, results, summary


FORMATS = ["exr", "hdr", "pfm", "png", "jpeg", "tiff", "normals-npy", "normals-exr", "mask-npy",
           "mask-png", "coefficients-json", "coefficients-npy", "depth-npy", "depth-exr",
           "colmap-text", "colmap-binary", "transforms", "opencv-yaml", "opencv-xml",
           "opencv-json", "opencv-npz"]


@pytest.mark.shared_data  # fuzz_results adds the damaged corpus when it is there
@pytest.mark.parametrize("format_name", FORMATS)
def test_fuzzed_files_read_or_raise_invlight_error(fuzz_results, format_name):
    cases, results, summary = fuzz_results
    mine = [case for case in cases
            if case["format"] == format_name and case["mutation"] != "damaged corpus"]
    assert len(mine) == CASES
    bad = [(case["mutation"], case["path"], results.get(case["case"], ("bad", "no result"))[1])
           for case in mine if results.get(case["case"], ("bad",))[0] == "bad"]
    assert bad == [], f"{format_name}: {len(bad)} of {len(mine)} cases failed; first: {bad[:3]}"
    # The mutations reach past the first check: some cases are refused, and (for most formats)
    # some still read, so the test is not only exercising the magic-number check.
    assert summary[format_name]["error"] > 0


def test_the_harness_reports_allocations_hangs_crashes_and_other_exceptions(tmp_path):
    """The worker's address-space cap, per-case timer and restart work: each failure is
    reported on its own case, and the cases after a crash still run."""
    (tmp_path / "x").write_bytes(b"")
    kinds = ["selftest-read", "selftest-allocate", "selftest-other-error", "selftest-hang",
             "selftest-read", "selftest-crash", "selftest-read"]
    cases = [{"case": index, "format": kind, "path": str(tmp_path / "x")}
             for index, kind in enumerate(kinds)]
    results = _run_worker(cases, tmp_path, timeout=1.0)
    outcomes = [results[index] for index in range(len(kinds))]
    assert [outcome for outcome, _ in outcomes] == ["read", "bad", "bad", "bad", "read", "bad", "read"]
    assert outcomes[1][1].startswith("MemoryError")
    assert outcomes[2][1].startswith("KeyError")
    assert outcomes[3][1].startswith("hang (per-case timer)")
    assert outcomes[5][1].startswith("crash (exit -6)")


@pytest.mark.shared_data
def test_every_damaged_exr_of_openexr_images_reads_or_raises(shared_data, fuzz_results):
    """OpenEXR's own corpus of damaged files (openexr-images Damaged/, ../shared/data/damaged).

    Each file is read in the worker process (with the fuzz cases), so a crash of the native
    decoder is a failure naming the file rather than the end of pytest.
    """
    cases, results, summary = fuzz_results
    damaged = [case for case in cases if case["mutation"] == "damaged corpus"]
    assert len(damaged) == 185, "the corpus of SOURCES.md has 185 files"
    outcomes = [results.get(case["case"], ("bad", "no result")) for case in damaged]
    bad = [(Path(case["path"]).name, detail)
           for case, (outcome, detail) in zip(damaged, outcomes) if outcome == "bad"]
    assert bad == [], f"{len(bad)} damaged files did not read or raise InvlightError: {bad[:5]}"
    # All but a handful are refused (SOURCES.md: one reads with OpenEXR 3.5's File API).
    assert summary["damaged"]["error"] >= 180
