"""Generate the synthetic datasets of invlight (see README.md in this folder).

    python data_synth/generate.py sample            # rebuild data_synth/sample (needs ../shared/data)
    python data_synth/generate.py envmap            # rebuild invlight/data/venice_sunset_128x64.exr
    python data_synth/generate.py RECIPE -o DIR [--seed N] [--size N] [--envmap FILE]
    python data_synth/generate.py all -o DIR        # every recipe into DIR/<recipe>

RECIPE is one of sphere, multiview, hard, sample, noisy (``invlight synth`` runs the same code).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPOSITORY = HERE.parent
SHARED_DATA = REPOSITORY.parent / "shared" / "data"
VENICE = SHARED_DATA / "envmaps" / "venice_sunset_1k.hdr"
VENICE_ORIGIN = {
    "origin": "HDRI Haven 'Venice Sunset' (CC0), 1k lat-long, via pmndrs/drei-assets@456060a2 "
              "hdri/venice_sunset_1k.hdr; a copy sits in ../shared/data/envmaps (see SOURCES.md)",
    "license": "CC0",
}


def _venice():
    from invlight import synth

    if not VENICE.exists():
        sys.exit(f"generate.py: {VENICE} is not there; the sample is made from it (see ../shared/data/SOURCES.md)")
    image, format, source = synth.load_envmap(VENICE)
    return image, format, source | VENICE_ORIGIN


def make_sample(directory: Path = HERE / "sample") -> Path:
    """The committed sample: four tetrahedral views of a sphere under the full 1k Venice map."""
    from invlight import synth

    image, format, source = _venice()
    dataset = synth.make_dataset("sample", envmap=image, envmap_format=format, envmap_source=source, seed=0)
    return synth.write_dataset(dataset, directory, overwrite=True)


def make_bundled_envmap() -> Path:
    """The 128 x 64 map shipped in the package: the 1k map area-averaged over 8 x 8 blocks."""
    from invlight import synth
    from invlight.io import write_exr

    image, format, _ = _venice()
    if format != "latlong" or image.shape[:2] != (512, 1024):
        sys.exit(f"generate.py: expected a 1024x512 lat-long map in {VENICE}; got {image.shape} {format}")
    return write_exr(synth.bundled_envmap_path(), synth.downsample_latlong(image, 8), half=True)


def main(argv=None) -> int:
    from invlight import synth

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=[*synth.RECIPES, "all", "envmap"], help="a recipe, all, or envmap")
    parser.add_argument("-o", "--output", type=Path, help="dataset folder (for all: a parent folder)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=None)
    parser.add_argument("--envmap", type=Path, default=None, help="lighting (default: the bundled map)")
    parser.add_argument("--force", action="store_true", help="replace an existing dataset")
    arguments = parser.parse_args(argv)
    start = time.perf_counter()
    if arguments.what == "envmap":
        print(f"wrote {make_bundled_envmap()}")
    elif arguments.what == "sample" and arguments.output is None:
        print(f"wrote {make_sample()}")
    else:
        if arguments.output is None:
            parser.error("-o/--output is required for a recipe")
        recipes = synth.RECIPES if arguments.what == "all" else (arguments.what,)
        for recipe in recipes:
            target = arguments.output / recipe if arguments.what == "all" else arguments.output
            if arguments.what == "all":
                arguments.output.mkdir(parents=True, exist_ok=True)
            synth.generate(recipe, target, seed=arguments.seed, size=arguments.size,
                           envmap=arguments.envmap, overwrite=arguments.force)
            print(f"wrote {target}")
    print(f"{time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
