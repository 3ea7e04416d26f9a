"""``croissant.json``: the repository in Croissant 1.1, MLCommons' JSON-LD for ML datasets.

:func:`build_croissant` makes the document from ``tomd_info.json`` (a
:class:`~._info.DatasetInfo`), the format's schema and the static text of
``loading_script/croissant_metadata.yaml`` (description, creators and the
Responsible-AI fields, from the paper); ``tomd convert`` writes it beside the
card (:func:`write_croissant`) and ``tomd validate`` compares a copy's with the
one its ``tomd_info.json`` gives (:func:`croissant_mismatch`).

What it holds:

* ``distribution``: every Parquet file as a ``cr:FileObject`` (its
  repository-relative path, size and sha256, as ``tomd_info.json`` records
  them), and per config a ``cr:FileSet`` whose ``includes`` are the config's
  ``data_files`` patterns. The file sets have no ``containedIn``: ``mlcroissant``
  reads them relative to the folder that holds ``croissant.json``, so the
  document describes a local or mirrored copy of the repository.
* ``recordSet``: per config, ``<config>_splits`` (``cr:Split``; each split's
  name and frame count) and ``<config>``, the rows: a ``split`` field, then one
  field per column of :func:`~.schema.features_dict` with its data type
  (``sc:ImageObject`` for the PNG/JPEG columns, read from the image struct's
  ``bytes``; ``cr:Int64``, ``cr:Float32``... for scalars; sub-fields for GNSS,
  IMU and the teleoperation command). ``split`` is the random split in the file
  name (``annotated``), the sequence's split from ``<config>_sequences``
  (``annotated_by_sequence``, a join on the sequence's folder) or the sequence
  itself (``sequences``). The lux splits ``test_low`` / ``test_medium`` /
  ``test_high`` overlap ``test``: Croissant's ``split`` takes one value per row,
  so they are the ``test`` rows of each ``illumination`` value, as the record
  set's description says; ``illumination_levels`` names the values.

Nothing here imports ``mlcroissant`` (a dev-only tool, as the checkers of
dataset tracks use it) or ``datasets``: the document is plain JSON.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import yaml

from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._card import citation, template_dir
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.errors import DatasetError
from tomd_datasets.illumination import level_range

__all__ = [
    "CONFORMS_TO",
    "build_croissant",
    "croissant_mismatch",
    "render_croissant",
    "write_croissant",
]

#: The specifications the document follows: Croissant, and its Responsible-AI vocabulary.
CONFORMS_TO: Final = (
    f"http://mlcommons.org/croissant/{schema.CROISSANT_VERSION}",
    "http://mlcommons.org/croissant/RAI/1.0",
)
_STATIC: Final = "croissant_metadata.yaml"
_CARD_STATIC: Final = "card_metadata.yaml"
_PARQUET: Final = "application/x-parquet"

#: The ``@context`` every Croissant 1.1 document carries (``mlcroissant`` warns on another).
_CONTEXT: Final[Mapping[str, Any]] = {
    "@language": "en",
    "@vocab": "https://schema.org/",
    "arrayShape": "cr:arrayShape",
    "citeAs": "cr:citeAs",
    "column": "cr:column",
    "conformsTo": "dct:conformsTo",
    "containedIn": "cr:containedIn",
    "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/",
    "description": {"@container": "@language"},
    "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract",
    "field": "cr:field",
    "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet",
    "format": "cr:format",
    "includes": "cr:includes",
    "isArray": "cr:isArray",
    "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath",
    "key": "cr:key",
    "md5": "cr:md5",
    "name": {"@container": "@language"},
    "parentField": "cr:parentField",
    "path": "cr:path",
    "recordSet": "cr:recordSet",
    "references": "cr:references",
    "regex": "cr:regex",
    "repeated": "cr:repeated",
    "replace": "cr:replace",
    "samplingRate": "cr:samplingRate",
    "sc": "https://schema.org/",
    "separator": "cr:separator",
    "source": "cr:source",
    "subField": "cr:subField",
    "transform": "cr:transform",
}

#: ``datasets`` value dtype → Croissant data type.
_DATA_TYPES: Final[Mapping[str, str]] = {
    "string": "sc:Text",
    "int8": "cr:Int8",
    "uint8": "cr:UInt8",
    "int32": "cr:Int32",
    "int64": "cr:Int64",
    "float32": "cr:Float32",
    "float64": "cr:Float64",
}

# Croissant's regex transform keeps the first group of a match at the start. mlcroissant
# applies a field's transforms again to a value already extracted when the field joins
# another record set (``references``), so each pattern also matches its own capture.
#: The random split in a labelled file's name.
_SPLIT_IN_NAME: Final = r"^(?:data/[^/]+/w\d+-)?(train|validation|test)(?:-[^/]+\.parquet)?$"
#: The sequence folder of any data file (the sequence's split name, :func:`schema.split_name`).
_FOLDER: Final = r"^(?:data/)?([^/]+?)(?:/[^/]+\.parquet)?$"


def _ref(uid: str) -> dict[str, str]:
    return {"@id": uid}


def _file_objects(info: DatasetInfo) -> list[dict[str, Any]]:
    return [
        {
            "@type": "cr:FileObject",
            "@id": rel,
            "name": rel,
            "description": f"rows of {f.sequence}, window {f.window}, group {f.group}",
            "contentUrl": rel,
            "contentSize": f"{f.bytes} B",
            "encodingFormat": _PARQUET,
            "sha256": f.sha256,
        }
        for rel, f in sorted(info.files.items())
    ]


def _row_splits(info: DatasetInfo, config: str) -> list[str]:
    """The splits that divide a config's rows, one split per row (its ``split`` values).

    ``sequences``: every split (a sequence each); the annotated configs: train,
    validation and test (their lux splits are parts of test).
    """
    splits = info.configs[config].splits
    if config == schema.SEQUENCES:
        return list(splits)
    return [s for s in schema.SPLITS if s in splits]


def _file_set_id(config: str) -> str:
    return f"{config}-parquet"


def _file_set(info: DatasetInfo, config: str) -> dict[str, Any]:
    splits = info.configs[config].splits
    includes = sorted({p for s in _row_splits(info, config) for p in splits[s].patterns})
    return {
        "@type": "cr:FileSet",
        "@id": _file_set_id(config),
        "name": _file_set_id(config),
        "description": f"the Parquet files of config {config} (its data_files patterns)",
        "encodingFormat": _PARQUET,
        "includes": includes,
    }


def _field(uid: str, about: str, **more: Any) -> dict[str, Any]:
    return {
        "@type": "cr:Field",
        "@id": uid,
        "name": uid.rsplit("/", 1)[-1],
        "description": about,
        **more,
    }


def _column_field(
    uid: str, file_set: str, column: str, feature: Mapping[str, Any], path: str | None = None
) -> dict[str, Any]:
    """A column (or, at ``path``, a member of a struct column) as a field; structs nest."""
    kind = feature.get("_type")
    about = schema.COLUMNS.get(column, "") if path is None else f"{column}.{path}"
    if kind is None:  # a struct
        subs = [
            _column_field(f"{uid}/{k}", file_set, column, v, k if path is None else f"{path}.{k}")
            for k, v in feature.items()
        ]
        return _field(uid, about, subField=subs)
    source: dict[str, Any] = {"fileSet": _ref(file_set), "extract": {"column": column}}
    if kind == "Image":  # datasets' image struct: the encoded bytes, or a path
        path = "bytes"
    if path is not None:
        source["transform"] = {"jsonPath": path}
    if kind == "ClassLabel":
        names = ", ".join(f"{i} = {n}" for i, n in enumerate(feature["names"]))
        return _field(uid, f"{about} ({names})", dataType="cr:Int64", source=source)
    dtype = "sc:ImageObject" if kind == "Image" else _DATA_TYPES[feature["dtype"]]
    return _field(uid, about, dataType=dtype, source=source)


def _split_fields(config: str) -> list[dict[str, Any]]:
    """The ``split`` field of a config's rows (and the join it needs for by-sequence splits)."""
    file_set = _file_set_id(config)
    if config != schema.ANNOTATED_BY_SEQUENCE:
        source = {
            "fileSet": _ref(file_set),
            "extract": {"fileProperty": "fullpath"},
            "transform": {"regex": _SPLIT_IN_NAME if config == schema.ANNOTATED else _FOLDER},
        }
        split = _field(f"{config}/split", "the row's split", dataType="sc:Text", source=source)
        return [{**split, "references": {"field": _ref(f"{config}_splits/name")}}]
    # a file's folder names its sequence, whose split is in the sequences record set
    folder = _field(
        f"{config}/sequence_folder",
        "the row's sequence folder under data/",
        dataType="sc:Text",
        source={
            "fileSet": _ref(file_set),
            "extract": {"fileProperty": "fullpath"},
            "transform": {"regex": _FOLDER},
        },
        references={"field": _ref(f"{config}_sequences/folder")},
    )
    split = _field(
        f"{config}/split",
        "the split of the row's sequence",
        dataType="sc:Text",
        source={"field": _ref(f"{config}_sequences/split")},
    )
    return [folder, split]


def _rows_record_set(info: DatasetInfo, config: str) -> dict[str, Any]:
    columns = [
        _column_field(f"{config}/{col}", _file_set_id(config), col, feature)
        for col, feature in schema.features_dict().items()
    ]
    lux = ", ".join(
        f"{schema.TEST_GROUPS[lv]}: illumination {i}"
        for i, lv in enumerate(schema.ILLUMINATION_NAMES)
        if schema.TEST_GROUPS[lv] in info.configs[config].splits
    )
    about = f"the rows of config {config}, with their split"
    if lux:
        about += f"; the card's lux splits are the test rows by illumination ({lux})"
    return {
        "@type": "cr:RecordSet",
        "@id": config,
        "name": config,
        "description": about,
        "field": _split_fields(config) + columns,
    }


def _text_field(uid: str, about: str, dtype: str = "sc:Text") -> dict[str, Any]:
    return _field(uid, about, dataType=dtype)


def _splits_record_set(info: DatasetInfo, config: str) -> dict[str, Any]:
    uid = f"{config}_splits"
    splits = info.configs[config].splits
    names = _row_splits(info, config)
    return {
        "@type": "cr:RecordSet",
        "@id": uid,
        "name": uid,
        "description": f"the splits of config {config}",
        "dataType": "cr:Split",
        "key": _ref(f"{uid}/name"),
        "field": [
            _text_field(f"{uid}/name", "the split's name"),
            _text_field(f"{uid}/num_examples", "its rows", "cr:Int64"),
        ],
        "data": [{f"{uid}/name": s, f"{uid}/num_examples": splits[s].num_examples} for s in names],
    }


def _sequences_record_set(info: DatasetInfo, config: str) -> dict[str, Any]:
    """``annotated_by_sequence``: the split of each sequence (folder under ``data/``)."""
    uid = f"{config}_sequences"
    folders: dict[str, str] = {}
    for split in _row_splits(info, config):
        for rel in info.configs[config].splits[split].files:
            entry = info.files.get(rel)
            if entry is not None:  # tomd validate reports a split file it does not list
                folders[schema.split_name(entry.sequence)] = split
    return {
        "@type": "cr:RecordSet",
        "@id": uid,
        "name": uid,
        "description": f"the split of each sequence in config {config}",
        "key": _ref(f"{uid}/folder"),
        "field": [
            _text_field(f"{uid}/folder", "the sequence's folder under data/"),
            _text_field(f"{uid}/split", "its split"),
        ],
        "data": [{f"{uid}/folder": k, f"{uid}/split": v} for k, v in sorted(folders.items())],
    }


def _levels_record_set() -> dict[str, Any]:
    uid = "illumination_levels"
    return {
        "@type": "cr:RecordSet",
        "@id": uid,
        "name": uid,
        "description": "the values of the illumination fields: lux at the frame time, binned",
        "key": _ref(f"{uid}/index"),
        "field": [
            _text_field(f"{uid}/index", "the illumination value", "cr:Int64"),
            _text_field(f"{uid}/name", "the level"),
            _text_field(f"{uid}/lux", "its lux range"),
        ],
        "data": [
            {f"{uid}/index": i, f"{uid}/name": lv, f"{uid}/lux": level_range(lv)}
            for i, lv in enumerate(schema.ILLUMINATION_NAMES)
        ]
        + [{f"{uid}/index": -1, f"{uid}/name": schema.UNKNOWN_LEVEL, f"{uid}/lux": "no reading"}],
    }


def _record_sets(info: DatasetInfo) -> list[dict[str, Any]]:
    out = [_levels_record_set()]
    for config in info.configs:
        out.append(_splits_record_set(info, config))
        if config == schema.ANNOTATED_BY_SEQUENCE:
            out.append(_sequences_record_set(info, config))
        out.append(_rows_record_set(info, config))
    return out


def _licence(hub_id: str) -> str:
    """A Hub licence id as Croissant prefers it (a URL), as the Hub's own Croissant does."""
    if hub_id in ("unknown", "other"):
        return hub_id
    return f"https://choosealicense.com/licenses/{hub_id}/"


def _static() -> tuple[dict[str, Any], dict[str, Any]]:
    """``croissant_metadata.yaml`` and ``card_metadata.yaml`` (name and keywords).

    Raises:
        DatasetError: either file is missing or is not a YAML mapping.
    """
    tdir = template_dir()
    out = []
    for name in (_STATIC, _CARD_STATIC):
        try:
            data = yaml.safe_load((tdir / name).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as err:
            raise DatasetError(f"{tdir / name}: cannot be read ({err})") from err
        if not isinstance(data, dict):
            raise DatasetError(f"{tdir / name}: not a YAML mapping")
        out.append(data)
    return out[0], out[1]


def _about_this_copy(info: DatasetInfo) -> dict[str, str]:
    """Generated sentences added to the static rai: fields: what this conversion holds."""
    read = sum(a.lidar_read for a in info.accounting.values())
    kept = sum(a.kept for a in info.accounting.values())
    levels: dict[str, int] = {}
    for f in info.files.values():
        if f.labelled:
            level = f.group.rsplit("-", 1)[-1]
            levels[level] = levels.get(level, 0) + f.rows
    by_level = ", ".join(f"{k} {v}" for k, v in sorted(levels.items())) or "none"
    sources = "; ".join(f"{s.sequence} ({s.kind}: {', '.join(s.files)})" for s in info.sources)
    return {
        "rai:dataCollectionRawData": f"This repository converts {len(info.sources)} "
        f"sequence(s): {sources}.",
        "rai:dataPreprocessingProtocol": f"This repository: written by {info.writer} in TOMD "
        f"format {info.format_version}, completion {info.settings.get('completion')}; "
        f"{kept} of {read} LiDAR sweeps kept, the others dropped by reason "
        f"({schema.INFO_FILE}, accounting).",
        "rai:dataBiases": f"Labelled frames in this repository by illumination: {by_level}.",
    }


def _rai(static: Mapping[str, Any], info: DatasetInfo) -> dict[str, Any]:
    """The static rai: fields, each generated sentence appended (to a text or a list)."""
    out = {k: v for k, v in static.items() if k.startswith("rai:")}
    for key, sentence in _about_this_copy(info).items():
        have = out.get(key)
        if isinstance(have, list):
            out[key] = [*have, sentence]
        else:
            out[key] = f"{have} {sentence}" if have else sentence
    return out


def build_croissant(info: DatasetInfo) -> dict[str, Any]:
    """The ``croissant.json`` document of a repository (see the module docstring).

    Raises:
        DatasetError: the static metadata files are missing or malformed.
    """
    static, card = _static()
    doc: dict[str, Any] = {
        "@context": dict(_CONTEXT),
        "@type": "sc:Dataset",
        "conformsTo": list(CONFORMS_TO),
        "name": card.get("pretty_name", "TOMD"),
    }
    doc.update({k: v for k, v in static.items() if not k.startswith("rai:")})
    doc["keywords"] = list(card.get("tags", []))
    doc["version"] = info.format_version  # of this repository's layout: TOMD has no other
    doc["license"] = _licence(str(info.settings.get("license", "unknown")))
    doc["citeAs"] = citation()
    doc.update(_rai(static, info))
    doc["distribution"] = _file_objects(info) + [_file_set(info, c) for c in info.configs]
    doc["recordSet"] = _record_sets(info)
    return doc


def render_croissant(info: DatasetInfo) -> str:
    """The text of ``croissant.json``: the document as indented JSON, one trailing newline."""
    return json.dumps(build_croissant(info), indent=1, ensure_ascii=False) + "\n"


def write_croissant(folder: Path, info: DatasetInfo) -> Path:
    """Write ``folder/croissant.json`` atomically; returns its path."""
    path = folder / schema.CROISSANT_FILE
    atomic_write_text(path, render_croissant(info))
    return path


def _by_id(items: object) -> dict[str, Any]:
    if not isinstance(items, list):
        return {}
    return {str(i.get("@id")): i for i in items if isinstance(i, dict)}


#: What a file object or file set says about the files (its prose is not compared).
_FILE_KEYS: Final = ("@type", "contentUrl", "contentSize", "sha256", "encodingFormat", "includes")


def _distribution_mismatch(got: dict[str, Any], want: dict[str, Any]) -> str | None:
    missing, extra = sorted(want.keys() - got.keys()), sorted(got.keys() - want.keys())
    if missing:
        return f"distribution lacks {missing[0]} ({len(missing)} missing)"
    if extra:
        return f"distribution has {extra[0]}, which {schema.INFO_FILE} does not list"
    for uid in sorted(want):
        for key in _FILE_KEYS:
            if got[uid].get(key) != want[uid].get(key):
                return f"{uid}: {key} {got[uid].get(key)!r} != {want[uid].get(key)!r}"
    return None


def croissant_mismatch(doc: object, info: DatasetInfo) -> str | None:
    """How a ``croissant.json`` differs from what ``info`` records; None when it does not.

    Compared: what comes from ``tomd_info.json``: the licence, the format version,
    every file (path, size, sha256), every config's file set, and the data of the
    record sets that hold it (splits and their sizes, the sequences' splits). Not
    compared: prose, and the fields, which come from the format's schema (a later
    release may describe them differently; ``mlcroissant`` checks them).

    Raises:
        DatasetError: the static metadata files are missing or malformed.
    """
    if not isinstance(doc, dict):
        return "not a JSON object"
    want = build_croissant(info)
    for key in ("license", "version"):
        if doc.get(key) != want[key]:
            return f"{key} {doc.get(key)!r} != {want[key]!r}"
    found = _distribution_mismatch(_by_id(doc.get("distribution")), _by_id(want["distribution"]))
    if found:
        return found
    got = _by_id(doc.get("recordSet"))
    for uid, record_set in _by_id(want["recordSet"]).items():
        if uid not in got:
            return f"no record set {uid}"
        if "data" in record_set and got[uid].get("data") != record_set["data"]:
            return f"record set {uid}: its data differ"
    return None
