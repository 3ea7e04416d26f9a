"""The dataset card: generated YAML front matter + the prose template of ``loading_script/``.

The YAML's ``configs:`` (data files per split) and ``dataset_info:`` (features,
split sizes) are generated from ``tomd_info.json`` and the schema, never hand
edited; ``datasets`` reads both (``dataset_info`` split sizes are verified when
a split is loaded).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from tomd_datasets.dataset import schema
from tomd_datasets.errors import DatasetError

__all__ = ["card_yaml", "render_card", "template_dir"]

_PLACEHOLDER = re.compile(r"\{\{(\w+)\}\}")


def template_dir() -> Path:
    """The repository's ``loading_script/`` folder (card template and YAML pieces).

    Raises:
        DatasetError: the folder is missing (an installation without it).
    """
    try:  # an installed wheel ships the folder as tomd_datasets.loading_script
        from importlib import resources

        shipped = Path(str(resources.files("tomd_datasets.loading_script")))
        if (shipped / "card_template.md").is_file():
            return shipped
    except (ModuleNotFoundError, TypeError):
        pass
    here = Path(__file__).resolve()
    for anc in here.parents:
        cand = anc / "loading_script"
        if (cand / "card_template.md").is_file():
            return cand
    raise DatasetError(
        "loading_script/card_template.md not found next to the tomd_datasets package; "
        "install tomd-datasets from its source tree (pip install -e .)"
    )


def _dropped(acc: dict[str, Any]) -> str:
    """``3 (no left image in tolerance: 2, corrupt point cloud: 1)`` or ``0``."""
    drops: dict[str, int] = acc.get("dropped", {})
    total = sum(drops.values())
    if not total:
        return "0"
    return f"{total} (" + ", ".join(f"{k}: {v}" for k, v in sorted(drops.items())) + ")"


def _messages(acc: dict[str, Any]) -> str:
    """Per-stream messages read, e.g. ``lidar 100, left 100, imu 4000``."""
    msgs: dict[str, int] = acc.get("messages", {})
    return ", ".join(f"{k} {v}" for k, v in sorted(msgs.items())) or "-"


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if n < limit:
            return name
    return "100K<n<1M"


def card_yaml(info: dict[str, Any], static: dict[str, Any] | None = None) -> dict[str, Any]:
    """The card's front matter as a dict (static pieces, then the generated keys)."""
    out: dict[str, Any] = dict(static or {})
    out["license"] = info["settings"]["license"]
    out["tomd_format_version"] = info["format_version"]
    total = sum(
        sum(s["num_examples"] for s in c["splits"].values())
        for name, c in info["configs"].items()
        if name != schema.SEQUENCES
    ) or sum(s["num_examples"] for c in info["configs"].values() for s in c["splits"].values())
    out["size_categories"] = [_size_category(total)]
    configs = []
    infos = []
    for name, c in info["configs"].items():
        data_files = []
        for split, groups in ((s, v["groups"]) for s, v in c["splits"].items()):
            globs = [schema.group_glob(name, g) for g in groups]
            data_files.append({"split": split, "path": globs[0] if len(globs) == 1 else globs})
        entry: dict[str, Any] = {"config_name": name, "data_files": data_files}
        if name == info["default_config"]:
            entry["default"] = True
        configs.append(entry)
        infos.append(
            {
                "config_name": name,
                "features": schema.features(name)._to_yaml_list(),
                "splits": [
                    {"name": s, "num_bytes": v["num_bytes"], "num_examples": v["num_examples"]}
                    for s, v in c["splits"].items()
                ],
                "download_size": c["download_size"],
                "dataset_size": c["dataset_size"],
            }
        )
    out["configs"] = configs
    out["dataset_info"] = infos
    return out


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def render_card(info: dict[str, Any], *, repo: str = "tomd") -> str:
    """README.md text: YAML front matter, then the template's prose filled from ``info``.

    Raises:
        DatasetError: the template is missing or names an unknown placeholder.
    """
    import yaml

    tdir = template_dir()
    static = yaml.safe_load((tdir / "card_metadata.yaml").read_text(encoding="utf-8")) or {}
    front = yaml.safe_dump(card_yaml(info, static), sort_keys=False, allow_unicode=True, width=100)
    configs_rows = []
    split_rows = []
    for name, c in info["configs"].items():
        configs_rows.append(
            [
                f"`{name}`" + (" (default)" if name == info["default_config"] else ""),
                ", ".join(f"`{s}`" for s in c["splits"]),
                sum(
                    v["num_examples"]
                    for s, v in c["splits"].items()
                    if s not in schema.TEST_GROUPS.values()
                ),
            ]
        )
        for s, v in c["splits"].items():
            split_rows.append([f"`{name}`", f"`{s}`", v["num_examples"], " + ".join(v["groups"])])
    notes = [*info.get("notes", [])]
    for c in info["configs"].values():
        notes += c.get("notes", [])
    notes += [f"{k} omitted: {v}" for k, v in info.get("omitted", {}).items()]
    cols = [[f"`{k}`", v] for k, v in schema.COLUMNS.items()]
    srcs = [
        [
            f"`{s['sequence']}`",
            s["kind"],
            "x".join(str(v) for v in s["image_size"]),
            s["calibration"],
            info["accounting"][s["sequence"]]["lidar_read"],
            info["accounting"][s["sequence"]]["kept"],
            _dropped(info["accounting"][s["sequence"]]),
            info["accounting"][s["sequence"]]["annotations"]["matched"],
            _messages(info["accounting"][s["sequence"]]),
        ]
        for s in info["sources"]
    ]
    ratios = ":".join(f"{r:g}" for r in info["settings"]["ratios"])
    values = {
        "writer": info["writer"],
        "requires": info["requires"],
        "format_version": info["format_version"],
        "repo": repo,
        "ratios": ratios,
        "seed": str(info["settings"]["seed"]),
        "completion": info["settings"]["completion"],
        "license": info["settings"]["license"],
        "configs_table": _table(["config", "splits", "frames"], configs_rows),
        "splits_table": _table(["config", "split", "frames", "stored as"], split_rows),
        "notes": "\n".join(f"- {n}" for n in notes) if notes else "",
        "columns_table": _table(["column", "content"], cols),
        "sources_table": _table(
            [
                "sequence",
                "kind",
                "image",
                "calibration",
                "LiDAR read",
                "frames kept",
                "dropped (by reason)",
                "labelled",
                "messages read",
            ],
            srcs,
        ),
    }
    text = (tdir / "card_template.md").read_text(encoding="utf-8")

    def fill(m: re.Match[str]) -> str:
        key = m.group(1)
        if key not in values:
            raise DatasetError(f"{tdir / 'card_template.md'}: unknown placeholder {{{{{key}}}}}")
        return str(values[key])

    return f"---\n{front}---\n\n{_PLACEHOLDER.sub(fill, text)}"
