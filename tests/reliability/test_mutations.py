"""A bounded mutation campaign: damaged inputs of every kind through ``tomd convert``.

One tiny synthetic sequence (1 s at 10 Hz, 32x18 images, an 8x64 LiDAR) is
written as a bag and as the released layout, with its annotation masks. Each
mutant damages one file of one kind (the four CSVs, calibration.txt, a left
PNG, a cloud, an annotation mask, the bag) by one mutation (bytes flipped, the
file cut short, a range zeroed, a line of garbage inserted) drawn from a seeded
generator, and is converted with ``--bad-rows error`` and ``--bad-rows skip``
by the CLI in this process. Every run ends one of two ways:

- refused (exit 2): stderr is exactly one line, ``tomd convert: error: ...``,
  naming the damaged file or the source holding it;
- converted (exit 0): the books balance in ``tomd_info.json``
  (``kept + dropped == lidar_read``, the per-file counts adding up to the
  per-reason ones) and every drop is printed, one line per reason with its
  count: frames, and (``skip``) the rows and messages left out.

Never a traceback (an exception other than the project's would escape
``main`` and fail the test), never a hang. A garbage line in a CSV is refused
with ``error`` and skipped, counted and printed with ``skip``. The campaign is
72 conversions of 10 frames: about 10 s on one core, after 7 s of synthesis.
"""

from __future__ import annotations

import json
import random
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from tomd_datasets.cli import main

SEQ = "TOMD_06_14_24_part1"
#: A kind of input: the file damaged, relative to the source copy ("" for the bag itself).
KINDS = {
    "imu-csv": "IMU/imu.csv",
    "gnss-csv": "GPS/navstafix.csv",
    "lux-csv": "Lux/illuminance.csv",
    "cmd-vel-csv": "Control/cmd_vel.csv",
    "calibration": "calibration.txt",
    "left-png": "Images/left/*",
    "cloud-npy": "Pointclouds/*",
    "mask-png": "<mask>",
    "bag": "<bag>",
}
CSV_KINDS = ("imu-csv", "gnss-csv", "lux-csv", "cmd-vel-csv")
_LINE = re.compile(r"^(\d+) (frame|row|message)s? dropped: (.+) \((.+)\)$")


def flip(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


def truncate(data: bytes, rng: random.Random) -> bytes:
    return data[: rng.randrange(len(data))]


def zero(data: bytes, rng: random.Random) -> bytes:
    a = rng.randrange(len(data))
    n = rng.randint(1, 64)
    return data[:a] + bytes(min(n, len(data) - a)) + data[a + n :]


def garbage(data: bytes, rng: random.Random) -> bytes:
    """A line of random bytes (no line break in it) after the first line of a text file,
    or random bytes at a random place of a binary one."""
    junk = bytes(rng.choice([b for b in range(256) if b not in (10, 13)]) for _ in range(16))
    first = data.find(b"\n")
    if first < 0 or b"\x00" in data[:512]:
        a = rng.randrange(len(data))
        return data[:a] + junk + data[a:]
    lines = data.split(b"\n")
    at = rng.randint(1, max(1, len(lines) - 1))
    return b"\n".join([*lines[:at], junk, *lines[at:]])


MUTATIONS: dict[str, Callable[[bytes, random.Random], bytes]] = {
    "flip": flip,
    "truncate": truncate,
    "zero": zero,
    "garbage": garbage,
}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("mutations") / "synth"
    cfg = SynthConfig(
        sequences=1, duration_s=1.0, image_size=(32, 18), lidar_beams=8, lidar_columns=64
    )
    write_synth(root, cfg, SynthOptions(jobs=1), progress=False)
    return root


def _source(pristine: Path, kind: str, work: Path) -> tuple[Path, Path, Path]:
    """A copy of the inputs for ``kind``: (source to convert, annotation folder, file to damage)."""
    ann = work / "annotations"
    shutil.copytree(pristine / "annotations", ann)
    if kind == "bag":
        (work / "bags").mkdir()
        src = work / "bags" / f"{SEQ}.bag"
        shutil.copy(pristine / "bags" / f"{SEQ}.bag", src)
        shutil.copy(pristine / "calibration.txt", work / "calibration.txt")
        return src, ann, src
    src = work / SEQ
    shutil.copytree(pristine / "TOMD" / SEQ, src)
    if kind == "mask-png":
        return src, ann, sorted((ann / SEQ).iterdir())[3]
    rel = KINDS[kind]
    target = sorted(src.glob(rel))[3] if rel.endswith("*") else src / rel
    return src, ann, target


def _refusal(err: str, names: tuple[Path, ...]) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("tomd convert: error: "), err
    assert any(str(n) in lines[0] for n in names), err


def _said(out: str) -> dict[tuple[str, str], int]:
    said: dict[tuple[str, str], int] = {}
    for line in out.splitlines():
        m = _LINE.match(line)
        if m:
            assert (m[2], m[3]) not in said, f"two lines for one reason: {out}"
            said[(m[2], m[3])] = int(m[1])
            assert SEQ in m[4], line  # names a file of the sequence
    return said


def _books(repo: Path, mode: str) -> dict[tuple[str, str], int]:
    info = json.loads((repo / "tomd_info.json").read_text())
    (acc,) = info["accounting"].values()
    assert acc["kept"] + sum(acc["dropped"].values()) == acc["lidar_read"]
    files = acc.get("dropped_files", {})
    assert {r: sum(f.values()) for r, f in files.items()} == acc["dropped"]
    books = {("frame", r): n for r, n in acc["dropped"].items()}
    skipped = acc.get("skipped", {})
    if mode == "error":
        assert not skipped, skipped
    for reason, by_file in skipped.items():
        unit = "row" if "CSV" in reason else "message"
        books[(unit, reason)] = sum(by_file.values())
    return books


def _convert(src: Path, ann: Path, out: Path, mode: str, capsys) -> tuple[int, str, str]:
    argv = ["convert", str(src), "--out", str(out), "--annotations", str(ann)]
    argv += ["--configs", "sequences", "--bad-rows", mode, "--quiet"]
    code = main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    return code, cap.out, cap.err


@pytest.mark.parametrize("mutation", list(MUTATIONS))
@pytest.mark.parametrize("kind", list(KINDS))
def test_mutant(pristine: Path, tmp_path: Path, capsys, kind: str, mutation: str) -> None:
    """One damaged file, both policies: a one-line refusal, or drops counted and printed."""
    rng = random.Random(f"{kind}/{mutation}")
    src, ann, target = _source(pristine, kind, tmp_path)
    target.write_bytes(MUTATIONS[mutation](target.read_bytes(), rng))
    for mode in ("error", "skip"):
        code, out, err = _convert(src, ann, tmp_path / f"out-{mode}", mode, capsys)
        assert code in (0, 2), (code, err)
        if code == 2:
            _refusal(err, (target, src))
            continue
        assert _said(out) == _books(tmp_path / f"out-{mode}", mode), out
        if kind in CSV_KINDS and mutation == "garbage":
            assert mode == "skip", f"{mode}: a garbage line was not refused: {out}"
            line = rf"^\d+ rows? dropped: unreadable CSV row \({SEQ}/{KINDS[kind]}\)$"
            assert re.search(line, out, re.M), out
    if kind in CSV_KINDS and mutation == "garbage":
        assert code == 0, f"skip refused a garbage line: {err}"


def _garble_row(csv: Path, row: int) -> str:
    """Garble the timestamp of data row ``row`` (1-based, as people count); returns it."""
    lines = csv.read_text().splitlines()
    stamp = lines[row].split(",")[0]
    lines[row] = lines[row].replace(stamp, stamp[:5] + "X" + stamp[6:], 1)
    csv.write_text("\n".join(lines) + "\n")
    return stamp


def test_bad_rows_skip_converts_a_garbled_row_and_says_every_drop(pristine, tmp_path, capsys):
    """One garbled cmd_vel row and one truncated cloud: ``error`` refuses in one line naming
    the file and the row; ``skip`` converts, and the row and the frame are counted in
    tomd_info.json, by reason and file, and printed, one line each."""
    src, ann, _ = _source(pristine, "cmd-vel-csv", tmp_path)
    csv = src / KINDS["cmd-vel-csv"]
    _garble_row(csv, 8)
    cloud = sorted((src / "Pointclouds").iterdir())[4]
    cloud.write_bytes(cloud.read_bytes()[:100])
    code, out, err = _convert(src, ann, tmp_path / "refused", "error", capsys)
    assert code == 2
    _refusal(err, (csv,))
    assert "row 9:" in err  # the 8th data row is the file's 9th line
    code, out, err = _convert(src, ann, tmp_path / "repo", "skip", capsys)
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if "dropped" in ln]
    assert lines == [
        f"1 frame dropped: corrupt point cloud ({SEQ}/Pointclouds/{cloud.name})",
        f"1 row dropped: unreadable CSV row ({SEQ}/Control/cmd_vel.csv)",
    ]
    info = json.loads((tmp_path / "repo" / "tomd_info.json").read_text())
    acc = info["accounting"][SEQ]
    assert acc["dropped_files"] == {"corrupt point cloud": {f"Pointclouds/{cloud.name}": 1}}
    assert acc["skipped"] == {"unreadable CSV row": {"Control/cmd_vel.csv": 1}}
    assert acc["kept"] == acc["lidar_read"] - 1 == 9
    assert acc["messages"]["cmd_vel"] == 9  # the row left out is no message
    assert info["settings"]["bad_rows"] == "skip"
    # the default's settings are those of releases before the option (no key)
    csv.write_bytes((pristine / "TOMD" / SEQ / KINDS["cmd-vel-csv"]).read_bytes())
    code, out, err = _convert(src, ann, tmp_path / "plain", "error", capsys)
    assert code == 0, err
    plain = json.loads((tmp_path / "plain" / "tomd_info.json").read_text())
    assert "bad_rows" not in plain["settings"]
    assert "skipped" not in plain["accounting"][SEQ]
    assert [ln for ln in out.splitlines() if "dropped" in ln] == lines[:1]


def test_a_far_off_stamp_plans_no_empty_windows(pristine, tmp_path, capsys):
    """A lux row stamped 30 years late (a digit flipped, still a timestamp) stretches the
    span to a million 30 s windows; only those holding LiDAR frames are planned."""
    from tomd_datasets.dataset.plan import ConvertOptions, make_plan

    src, ann, _ = _source(pristine, "lux-csv", tmp_path)
    csv = src / KINDS["lux-csv"]
    lines = csv.read_text().splitlines()
    lines[-1] = lines[-1].replace("17183", "27183", 1)
    csv.write_text("\n".join(lines) + "\n")
    plan = make_plan([src], ConvertOptions(configs=("sequences",), progress=False))
    assert [(s.window, s.frames, s.first) for s in plan.shards] == [(0, 10, True)]
    code, _, err = _convert(src, ann, tmp_path / "repo", "error", capsys)
    assert code == 0, err
