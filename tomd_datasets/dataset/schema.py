"""The on-disk format of a converted TOMD repository, defined once.

Everything a writer, a reader or a validator needs to agree on lives here:
the format version and its compatibility rule, the file layout (path
templates), the configs and splits, the column names, their encodings, and
the ``datasets`` features. Nothing here imports ``datasets`` or ``pyarrow`` at
module level; :func:`features` and :func:`arrow_schema` do, when called.

Layout of a repository (``DIR`` is what ``tomd convert --out`` writes and what
``tomd push`` uploads)::

    DIR/README.md                                  the dataset card (YAML + prose)
    DIR/tomd_info.json                             format version, settings, accounting,
                                                   split sizes, sha256 of every data file
    DIR/croissant.json                             the same repository in Croissant 1.1
                                                   (files, record sets, splits, RAI fields)
    DIR/data/<sequence>/w<window>-<group>-<part>.parquet

Every stored frame is in exactly one file. A file holds one time window of one
sequence and one *group*: ``unlabelled``, or ``<split>-<level>`` for labelled
frames, with ``split`` the frame's random split (train / validation / test,
decided by the plan from the annotation keys) and ``level`` its illumination
(low / medium / high / unknown). The configs are sets of ``data_files`` over
the same files:

- ``annotated``: ``train`` = every ``*-train-*`` file, ...; ``test_low`` =
  every ``*-test-low-*`` file; ``test`` = every ``*-test-*`` file;
- ``annotated_by_sequence``: the labelled files of whole sequences per split,
  and its ``test_<level>`` the test sequences' ``*-<level>-*`` files;
- ``sequences``: every file of a sequence (labelled and unlabelled), one split
  per sequence; rows come window by window, grouped by file within a window
  (sort by ``frame_index`` for time order).

Version policy: ``FORMAT_VERSION`` is ``MAJOR.MINOR``. A minor bump only adds
(optional columns, metadata keys); any reader of the same major reads it. A
major bump changes a column, an encoding or the layout; readers refuse other
majors, and the message names the package release to install, taken from the
repository's own ``tomd_info.json`` (``requires``) when it is newer than us.
"""

from __future__ import annotations

import json
import re
from typing import TYPE_CHECKING, Any, Final

from tomd_datasets.illumination import ILLUMINATION_LEVELS, level_range
from tomd_datasets.illumination import UNKNOWN_LEVEL as _UNKNOWN

if TYPE_CHECKING:
    import datasets
    import pyarrow as pa

__all__ = [
    "ANNOTATED",
    "ANNOTATED_BY_SEQUENCE",
    "CALIBRATION",
    "CARD_FILE",
    "CMD_VEL",
    "COLUMNS",
    "CONFIGS",
    "CROISSANT_FILE",
    "CROISSANT_VERSION",
    "DATA_DIR",
    "DEFAULT_CONFIG",
    "DENSE_DEPTH",
    "DEPTH_SCALE",
    "FORMAT_MAJOR",
    "FORMAT_VERSION",
    "FRAME_INDEX",
    "GNSS",
    "ILLUMINATION",
    "ILLUMINATION_NAMES",
    "IMAGE_COLUMNS",
    "IMU",
    "INCOMPLETE_CARD",
    "INCOMPLETE_KEY",
    "INFO_FILE",
    "LEFT",
    "LEFT_TIMESTAMP",
    "LUX",
    "MASK",
    "PARQUET_METADATA_KEY",
    "REQUIRES",
    "RIGHT",
    "RIGHT_TIMESTAMP",
    "ROW_GROUP_MAX_BYTES",
    "ROW_GROUP_MAX_ROWS",
    "SEQUENCE",
    "SEQUENCES",
    "SHARD_MAX_BYTES",
    "SPARSE_DEPTH",
    "SPLITS",
    "TEST",
    "TEST_GROUPS",
    "TEST_UNKNOWN",
    "TIMESTAMP",
    "TRAIN",
    "UNKNOWN_LEVEL",
    "UNLABELLED",
    "VALIDATION",
    "WORK_DIR",
    "arrow_schema",
    "features",
    "features_dict",
    "features_yaml",
    "is_incomplete_card",
    "labelled_group",
    "parse_version",
    "piece_glob",
    "piece_path",
    "sequence_dir",
    "split_name",
]

# -- version -----------------------------------------------------------------------------

#: The format this package writes (``MAJOR.MINOR``, see the module docstring).
FORMAT_VERSION: Final = "2.0"
FORMAT_MAJOR: Final = 2
#: The package requirement that reads :data:`FORMAT_VERSION` (recorded in every repository).
REQUIRES: Final = "tomd-datasets>=0.1"


def parse_version(text: str) -> tuple[int, int]:
    """``"1.0"`` → ``(1, 0)``; raises ``ValueError`` on anything else."""
    m = re.fullmatch(r"(\d+)\.(\d+)", str(text).strip())
    if not m:
        raise ValueError(f"format version must look like 1.0, got {text!r}")
    return int(m.group(1)), int(m.group(2))


# -- layout ------------------------------------------------------------------------------

CARD_FILE: Final = "README.md"
INFO_FILE: Final = "tomd_info.json"
#: The repository described in Croissant (MLCommons' JSON-LD), beside the card.
CROISSANT_FILE: Final = "croissant.json"
#: The Croissant version :data:`CROISSANT_FILE` follows.
CROISSANT_VERSION: Final = "1.1"
DATA_DIR: Final = "data"
#: Scratch space of a conversion inside DIR. Hidden (leading dot), so that
#: ``datasets`` never picks up its files when it infers data files from DIR.
WORK_DIR: Final = ".tomd-work"
#: Key of the Parquet schema metadata that holds format version, config and group.
PARQUET_METADATA_KEY: Final = "tomd"
#: YAML key that marks :data:`INCOMPLETE_CARD`.
INCOMPLETE_KEY: Final = "tomd_incomplete"
#: The card that stands in while ``data/`` is being replaced. Without any card
#: ``datasets`` infers splits from file names and would load every config's
#: ``train-*`` files as one split; this one names a config whose files never
#: exist, so ``load_dataset`` fails cleanly until the real card replaces it.
INCOMPLETE_CARD: Final = f"""---
{INCOMPLETE_KEY}: true
configs:
- config_name: incomplete
  data_files:
  - split: train
    path: {WORK_DIR}/incomplete/none-*.parquet
---

# Conversion in progress

`tomd convert` is writing this folder, or was interrupted while doing so: rerun the
same command to finish it.
"""


def is_incomplete_card(text: str) -> bool:
    """True when a card's text is :data:`INCOMPLETE_CARD` (an unfinished conversion)."""
    return f"\n{INCOMPLETE_KEY}: true\n" in text[:512]


#: Group of the frames without a mask (stored only when ``sequences`` is written).
UNLABELLED: Final = "unlabelled"
#: Illumination level of a labelled file whose frames have no lux reading.
UNKNOWN_LEVEL: Final = _UNKNOWN


def labelled_group(split: str, level: str) -> str:
    """Group name of labelled frames of one random split and illumination level."""
    return f"{split}-{level}"


def sequence_dir(sequence: str) -> str:
    """The folder under ``data/`` of one sequence's files."""
    return f"{DATA_DIR}/{split_name(sequence)}"


def piece_path(sequence: str, window: int, group: str, part: int) -> str:
    """Repository-relative path of one Parquet file (POSIX separators)."""
    return f"{sequence_dir(sequence)}/w{window:05d}-{group}-{part:03d}.parquet"


def piece_glob(sequence: str | None, infix: str) -> str:
    """``data_files`` pattern of the files of ``sequence`` (``None``: all) whose name has
    ``-<infix>-`` (a split, a level or a group); ``infix`` ``""`` matches every file."""
    folder = f"{DATA_DIR}/*" if sequence is None else sequence_dir(sequence)
    return f"{folder}/*-{infix}-*.parquet" if infix else f"{folder}/*.parquet"


# -- sizing ------------------------------------------------------------------------------

#: Largest Parquet file (bytes, on disk): the Hub's and streaming readers' comfort zone.
SHARD_MAX_BYTES: Final = 500 * 1024 * 1024
#: Row groups are capped by rows and by bytes: a full-size row is several MB of
#: PNGs, and streaming readers / the Hub viewer hold a whole row group in memory.
ROW_GROUP_MAX_ROWS: Final = 32
ROW_GROUP_MAX_BYTES: Final = 64 * 1024 * 1024

# -- configs and splits ------------------------------------------------------------------

ANNOTATED: Final = "annotated"
ANNOTATED_BY_SEQUENCE: Final = "annotated_by_sequence"
SEQUENCES: Final = "sequences"
DEFAULT_CONFIG: Final = ANNOTATED
CONFIGS: Final = (ANNOTATED, ANNOTATED_BY_SEQUENCE, SEQUENCES)

TRAIN: Final = "train"
VALIDATION: Final = "validation"
TEST: Final = "test"
SPLITS: Final = (TRAIN, VALIDATION, TEST)
#: The illumination levels, in ClassLabel order (bands: :mod:`tomd_datasets.illumination`).
ILLUMINATION_NAMES: Final = ILLUMINATION_LEVELS
#: test frames by illumination level: split name per level.
TEST_GROUPS: Final = {name: f"test_{name}" for name in ILLUMINATION_NAMES}
#: test frames without a lux reading: part of ``test``, of no lux split.
TEST_UNKNOWN: Final = "test_unknown"


def split_name(sequence: str) -> str:
    """A sequence name as a ``datasets`` split name (``\\w+``; other characters → ``_``)."""
    out = re.sub(r"\W", "_", sequence)
    return out or "_"


# -- columns -----------------------------------------------------------------------------

SEQUENCE: Final = "sequence"
FRAME_INDEX: Final = "frame_index"
TIMESTAMP: Final = "timestamp_ns"
LEFT_TIMESTAMP: Final = "left_timestamp_ns"
RIGHT_TIMESTAMP: Final = "right_timestamp_ns"
LEFT: Final = "left"
RIGHT: Final = "right"
SPARSE_DEPTH: Final = "sparse_depth"
DENSE_DEPTH: Final = "dense_depth"
MASK: Final = "mask"
LUX: Final = "lux"
ILLUMINATION: Final = "illumination"
GNSS: Final = "gnss"
IMU: Final = "imu"
CMD_VEL: Final = "cmd_vel"
CALIBRATION: Final = "calibration"

#: Depth PNGs hold ``round(metres × DEPTH_SCALE)`` as uint16, 0 = no depth (the
#: KITTI / ORFD convention): steps of 1/256 m, up to 255.99 m.
DEPTH_SCALE: Final = 256.0

#: Columns stored as PNG bytes in an ``Image`` feature.
IMAGE_COLUMNS: Final = (LEFT, RIGHT, SPARSE_DEPTH, DENSE_DEPTH, MASK)

#: Column → what it holds (units, encoding); the card's column table comes from here.
COLUMNS: Final[dict[str, str]] = {
    SEQUENCE: "sequence (recording) name",
    FRAME_INDEX: "index of the LiDAR sweep in its sequence, from 0, dropped sweeps counted",
    TIMESTAMP: "LiDAR sweep time, integer ns since the Unix epoch (the frame clock)",
    LEFT_TIMESTAMP: "time of the matched left image, ns",
    RIGHT_TIMESTAMP: "time of the matched right image, ns (null when none)",
    LEFT: "left rectified image, RGB: the recorded PNG/JPEG bytes where the source stored "
    "it encoded (pass-through, see the card), else lossless PNG",
    RIGHT: "right rectified image, as left (null when none, or when the sequences config "
    "was not written)",
    SPARSE_DEPTH: "D_s: LiDAR projected into the left image; uint16 PNG, metres x 256, 0 = none",
    DENSE_DEPTH: "D_d: D_s completed by IP_Basic; uint16 PNG, metres x 256, 0 = none",
    MASK: "traversability: 8-bit PNG, 1 = traversable, 0 = not (null when unlabelled)",
    LUX: "illuminance at the frame time, lux (null when the lux meter had no reading)",
    ILLUMINATION: " / ".join(f"{lv} ({level_range(lv)})" for lv in ILLUMINATION_LEVELS)
    + "; -1: lux unknown",
    GNSS: "NavSatFix nearest in time: lat/lon (deg), alt (m), status, ENU covariance (m^2)",
    IMU: "IMU at the frame time: orientation quaternion, angular velocity (rad/s), "
    "linear acceleration (m/s^2)",
    CMD_VEL: "last teleop command: linear (m/s) and angular (rad/s) velocity",
    CALIBRATION: "the LiDAR->camera calibration used for D_s, as JSON "
    "(R, t in m, K in px for the stored image size)",
}

_COV = ("ee", "en", "eu", "ne", "nn", "nu", "ue", "un", "uu")


def _value(dtype: str) -> dict[str, str]:
    return {"dtype": dtype, "_type": "Value"}


def features_dict() -> dict[str, Any]:
    """The row features in ``datasets``' own serialised form (``Features.to_dict()``).

    The one definition of the columns' types: :func:`features` parses it with
    ``datasets``; :func:`arrow_schema` and :func:`features_yaml` translate it
    without importing ``datasets``, so ``tomd convert`` does not load it
    (about a second of start-up per process). Only scalar ``Value``,
    ``Image``, ``ClassLabel`` and nested structs are used: ``datasets`` 4+
    writes list features as ``List``, a type 3.x does not know, and 3.6 must
    be able to read these repositories. A fresh dict on every call.
    """
    f64 = _value("float64")
    xyz = {a: f64 for a in "xyz"}
    image = {"_type": "Image"}
    # one schema for every config: the configs share their files
    return {
        SEQUENCE: _value("string"),
        FRAME_INDEX: _value("int32"),
        TIMESTAMP: _value("int64"),
        LEFT_TIMESTAMP: _value("int64"),
        LEFT: dict(image),
        RIGHT_TIMESTAMP: _value("int64"),
        RIGHT: dict(image),
        SPARSE_DEPTH: dict(image),
        DENSE_DEPTH: dict(image),
        MASK: dict(image),
        LUX: _value("float32"),
        ILLUMINATION: {"names": list(ILLUMINATION_NAMES), "_type": "ClassLabel"},
        GNSS: {
            "latitude": f64,
            "longitude": f64,
            "altitude": f64,
            "status": _value("int8"),
            "covariance_type": _value("uint8"),
            "covariance": {c: f64 for c in _COV},
        },
        IMU: {
            "orientation": {a: f64 for a in "xyzw"},
            "angular_velocity": dict(xyz),
            "linear_acceleration": dict(xyz),
        },
        CMD_VEL: {"linear": dict(xyz), "angular": dict(xyz)},
        CALIBRATION: _value("string"),
    }


def features(config: str) -> datasets.Features:
    """The ``datasets.Features`` of one config (the same for every config): :func:`features_dict`.

    Raises:
        ValueError: ``config`` is not one of :data:`CONFIGS`.
    """
    import datasets as ds  # heavy: datasets (seconds); the schema constants need none of it

    if config not in CONFIGS:
        raise ValueError(f"unknown config {config!r}; configs are {', '.join(CONFIGS)}")
    return ds.Features.from_dict(features_dict())


def _arrow_type(feature: dict[str, Any]) -> pa.DataType:
    import pyarrow as pa

    kind = feature.get("_type")
    if kind == "Value":
        return pa.type_for_alias(feature["dtype"])
    if kind == "Image":  # datasets' storage of an image: its bytes, or a path
        return pa.struct({"bytes": pa.binary(), "path": pa.string()})
    if kind == "ClassLabel":
        return pa.int64()
    if kind is None:
        return pa.struct([pa.field(k, _arrow_type(v)) for k, v in feature.items()])
    raise ValueError(f"no Arrow type for feature type {kind!r}")  # pragma: no cover


def arrow_schema() -> pa.Schema:
    """The Parquet schema of every stored row, as ``features(c).arrow_schema`` gives it.

    The same fields, and the same ``huggingface`` metadata (the features as
    JSON), from which ``datasets`` reads a file's features; built with pyarrow
    alone (``tests/tomd_datasets/dataset/test_schema.py`` checks it against
    ``datasets``).
    """
    import pyarrow as pa

    feats = features_dict()
    meta = {"huggingface": json.dumps({"info": {"features": feats}})}
    return pa.schema([pa.field(k, _arrow_type(v)) for k, v in feats.items()], metadata=meta)


def _yaml_feature(feature: dict[str, Any]) -> dict[str, Any]:
    kind = feature.get("_type")
    if kind == "Value":
        return {"dtype": feature["dtype"]}
    if kind == "Image":
        return {"dtype": "image"}
    if kind == "ClassLabel":  # the Hub wants the label ids as string keys
        names = {str(i): name for i, name in enumerate(feature["names"])}
        return {"dtype": {"class_label": {"names": names}}}
    return {"struct": [{"name": k, **_yaml_feature(v)} for k, v in feature.items()]}


def features_yaml() -> list[dict[str, Any]]:
    """The card's ``dataset_info.features``: the YAML form ``datasets`` writes of the features."""
    return [{"name": k, **_yaml_feature(v)} for k, v in features_dict().items()]


#: Order of the 3×3 covariance entries stored under ``gnss.covariance`` (row-major ENU).
GNSS_COVARIANCE_KEYS: Final = _COV
