"""The library names no dataset and no object of one (issue 27).

Measurements on real photographs live in docs/design/*.md; the library's code, comments,
docstrings and error messages say "a one-paint object" or "on real photos
(docs/design/photos.md)". The rule, applied to every text file under invlight/ (a file that
decodes as UTF-8 and holds no NUL byte), whole words, any case:

1. the dataset's name, DiLiGenT, anywhere;
2. the names of its objects that are not words this code otherwise uses (bear, buddha, goblet,
   harvest, pot1, pot2), anywhere;
3. the names of its objects that are also ordinary words (ball: "a ball in a photo"; cat; cow;
   reading: "reading a file") only where a line uses them as an object's name: followed by a
   figure ("cat 3.31°", "ball: 0.8"), by a photo subset or "figure" ("cat every 4th photo", "the
   reading figure"), by "'s" and something measured of an object ("the cat's albedo", "the
   ball's lights"), as a name in parentheses ("(the cat)", "(cat: 5°)"), or listed with another
   of these names ("cat, reading").
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "invlight"

#: Rules 1 and 2: flagged anywhere.
ALWAYS = ("diligent", "bear", "buddha", "goblet", "harvest", "pot1", "pot2")
#: Rule 3: object names that are also ordinary words.
WORDS = ("ball", "cat", "cow", "reading")
#: What a measurement log says of an object after "X's".
MEASURED = ("light", "lights", "highlight", "highlights", "albedo", "map", "paint", "paints", "misfit", "misfits",
            "target", "photos", "eyes", "feet", "every", "intensity", "intensities", "regions", "one-region")

_WORD = "(?:" + "|".join(WORDS) + ")"
RULES = {
    "dataset or object name": rf"\b(?:{'|'.join(ALWAYS)})\b",
    "object with a figure": rf"\b{_WORD}(?:'s|:)?\s+\d",
    "object with a photo subset": rf"\b{_WORD}\s+every\s+(?:\d+(?:st|nd|rd|th)|other)\b",
    "the reading figure": r"\breading\s+figures?\b",
    "something measured of an object": rf"\b{_WORD}'s\s+(?:{'|'.join(MEASURED)})\b",
    "object named in parentheses": rf"\(\s*(?:the\s+)?{_WORD}\s*[:)]",
    "objects listed together": rf"\b{_WORD}\s*(?:,|/|\band\b|\bor\b)\s*(?:the\s+)?{_WORD}\b",
}
PATTERNS = {name: re.compile(pattern, re.IGNORECASE) for name, pattern in RULES.items()}


def offences_in_text(text: str) -> list[tuple[int, str, str]]:
    """(line number, rule, line) of every line that names a dataset object."""
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for rule, pattern in PATTERNS.items():
            if pattern.search(line):
                found.append((number, rule, line.strip()))
                break
    return found


def text_files(root: Path):
    """Every file under ``root`` that decodes as UTF-8 and holds no NUL byte, with its text."""
    for path in sorted(root.rglob("*")):
        if not path.is_file() or "__pycache__" in path.parts:
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            yield path, data.decode("utf-8")
        except UnicodeDecodeError:
            continue


def offences(root: Path) -> list[str]:
    """"file:line: [rule] text" of every offending line under ``root``."""
    return [f"{path.relative_to(root.parent)}:{number}: [{rule}] {line}"
            for path, text in text_files(root) for number, rule, line in offences_in_text(text)]


def test_library_names_no_dataset_object():
    found = offences(LIBRARY)
    assert not found, ("library text names a dataset object (move the figure to docs/design/, say "
                       "'on real photos'):\n" + "\n".join(found))


def test_the_scan_reads_every_python_file_of_the_library():
    scanned = {path for path, _ in text_files(LIBRARY)}
    python = {path for path in LIBRARY.rglob("*.py") if "__pycache__" not in path.parts}
    assert python and python <= scanned


# Each rule, planted: a line as the measurement logs wrote it.
PLANTED = [
    "# on DiLiGenT (every 2nd photo) the lights were off",
    "    unconstrained fit (the bear: 3 pixels) trades ambient",
    "Buddha and goblet were not run",
    "`harvest` / pot1 / POT2",
    "leaves cat 0.84°, reading 1.49°",
    "    (ball: 0.8° off)",
    "A direct fit broke on the cat every 4th photo",
    "interreflections of the reading figure are a second bright area",
    "the Cat's albedo correlates with its normals",
    "    a painted one (the cat) needs 8",
    "the issue's cat, reading targets",
    "the ball's lights are 0.5° off",
    "a cow's highlights",
]

# Ordinary words, as the library uses them: none may be flagged.
ORDINARY = [
    '"""Normals of a ball in a photo."""',
    "its axis a (the direction of the ball's centre) and",
    "mesh (centred, scaled to the unit ball)",
    '    return Progress(TextColumn("reading"), BarColumn())',
    "# --- reading ------------------------------------------------",
    "For reading files while the caller computes: the reading thread stops",
    "of the reading and the output: ``colorspace``, ``clip``",
    "items, reading, fitting and the statistics",
    "Reading it back with read_image gives v to within half a code",
    "keep reading while the fit compiles its sums (2 chunks ahead)",
    "a circle the camera cannot see as a ball (its cone would be 90° wide)",
    "concatenate the arrays (cat them) along the first axis",
    "a painted object; a one-paint object; on real photos (docs/design/photos.md)",
]


def test_the_rule_flags_each_planted_line(tmp_path):
    package = tmp_path / "invlight" / "sub"
    package.mkdir(parents=True)
    (package / "module.py").write_text("\n".join(ORDINARY + PLANTED) + "\n", encoding="utf-8")
    (package / "NOTES.md").write_text("Fine text.\nMeasured on DiLiGenT's cat.\n", encoding="utf-8")
    (package / "data.exr").write_bytes(b"\x76\x2f\x31\x01\0\0DiLiGenT bear\0")  # binary: not text
    found = offences(tmp_path / "invlight")
    first = len(ORDINARY) + 1  # the planted lines follow the ordinary ones
    expected = ["invlight/sub/NOTES.md:2: "] + [f"invlight/sub/module.py:{first + i}: " for i in range(len(PLANTED))]
    assert [entry[:entry.index("[")] for entry in found] == expected, "\n".join(found)
    assert "[dataset or object name] Measured on DiLiGenT's cat." in found[0]


def test_the_rule_passes_ordinary_words():
    text = "\n".join(ORDINARY)
    assert offences_in_text(text) == []
    # and every planted line is flagged alone too (no rule relies on a neighbouring line)
    for line in PLANTED:
        assert len(offences_in_text(line)) == 1, line
